"""Sans-I/O RTDE (UR Real-Time Data Exchange), protocol versions 1 and 2.

Bytes in, events out: no sockets, threads or clocks. See :mod:`.connection` for
the theory of operation and docs/protocol.md for the wire facts it encodes.
"""

from protocol.rtde.connection import (
    NEED_DATA,
    SUPPORTED_VERSIONS,
    V1_OUTPUT_RECIPE_ID,
    ConnectionClosed,
    ConnectionState,
    Event,
    NeedData,
    Role,
    RTDEConnection,
)
from protocol.rtde.datatypes import IN_USE, NOT_FOUND, DataType, Value
from protocol.rtde.errors import LocalProtocolError, ProtocolError, RemoteProtocolError
from protocol.rtde.header import MAX_PACKAGE_SIZE, FrameBuffer, PackageType
from protocol.rtde.messages import (
    MAX_VARIABLE_LIST_BYTES,
    ControlPackagePause,
    ControlPackagePauseReply,
    ControlPackageSetupInputs,
    ControlPackageSetupInputsReply,
    ControlPackageSetupOutputs,
    ControlPackageSetupOutputsReply,
    ControlPackageStart,
    ControlPackageStartReply,
    DataPackage,
    GetURControlVersion,
    GetURControlVersionReply,
    Message,
    MessageLevel,
    Request,
    RequestProtocolVersion,
    RequestProtocolVersionReply,
    TextMessage,
)
from protocol.rtde.recipe import Recipe
from protocol.rtde.variables import INPUTS, OUTPUTS, Variable, input_type, output_type

__all__ = [
    "INPUTS",
    "IN_USE",
    "MAX_PACKAGE_SIZE",
    "MAX_VARIABLE_LIST_BYTES",
    "NEED_DATA",
    "NOT_FOUND",
    "OUTPUTS",
    "SUPPORTED_VERSIONS",
    "V1_OUTPUT_RECIPE_ID",
    "ConnectionClosed",
    "ConnectionState",
    "ControlPackagePause",
    "ControlPackagePauseReply",
    "ControlPackageSetupInputs",
    "ControlPackageSetupInputsReply",
    "ControlPackageSetupOutputs",
    "ControlPackageSetupOutputsReply",
    "ControlPackageStart",
    "ControlPackageStartReply",
    "DataPackage",
    "DataType",
    "Event",
    "FrameBuffer",
    "GetURControlVersion",
    "GetURControlVersionReply",
    "LocalProtocolError",
    "Message",
    "MessageLevel",
    "NeedData",
    "PackageType",
    "ProtocolError",
    "RTDEConnection",
    "Recipe",
    "RemoteProtocolError",
    "Request",
    "RequestProtocolVersion",
    "RequestProtocolVersionReply",
    "Role",
    "TextMessage",
    "Value",
    "Variable",
    "input_type",
    "output_type",
]
