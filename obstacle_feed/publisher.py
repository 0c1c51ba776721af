"""The feed's zenoh I/O: scene publisher, describe queryable, liveliness token.

The only module of the feed that talks to zenoh (besides building its
configuration in :mod:`obstacle_feed.zenoh_config`). :class:`ScenePublisher`
opens one session and declares, all under ``swerve/<cell>/obstacles/``:

* a publisher on :func:`protocol.wire.keys.scene_key`: express (no batching, each
  scene leaves at once), drop on congestion (a stale scene is worth nothing),
  real-time priority;
* a queryable on :func:`protocol.wire.keys.describe_key`, answered from zenoh's
  thread with the bytes the ``describe`` callable returns (it must only read
  state the feed replaces whole, never mutates);
* a liveliness token on :func:`protocol.wire.keys.feed_liveliness_key`, which
  peers see vanish when the feed stops, is killed, or freezes past the lease.

:meth:`ScenePublisher.close` undeclares them in the reverse order (token
first, so that "the feed is gone" is announced before the last scene) and
closes the session, within :data:`CLOSE_TIMEOUT_S`: a wedged zenoh close
(seen under load, docs/configuration.md, "Real-time scheduling") is logged with
every Python thread's stack and left behind rather than waited for
(:func:`finish_within`).
"""

from __future__ import annotations

import faulthandler
import logging
import re
import sys
import threading
from collections.abc import Callable, Sequence
from typing import Any, Final

import zenoh

from obstacle_feed.errors import FeedError, ListenError
from protocol.wire.keys import describe_key, feed_liveliness_key, scene_key

__all__ = ["CLOSE_TIMEOUT_S", "ScenePublisher", "finish_within", "open_error"]

log = logging.getLogger(__name__)

_OS_REASON: Final = re.compile(r"([A-Za-z][^\[\]:]*?\(os error \d+\))")

CLOSE_TIMEOUT_S: Final = 3.0
"""How long :meth:`ScenePublisher.close` waits for zenoh [s]: a healthy close
takes milliseconds; the launcher's SIGTERM grace is 10 s."""


def finish_within(action: Callable[[], None], timeout_s: float, what: str) -> bool:
    """Run ``action`` on a daemon thread; give up on it after ``timeout_s``.

    Args:
        action: The blocking call (it must not need the calling thread).
        timeout_s: How long to wait for it [s].
        what: What it does, for the log ("closing the zenoh session").

    Returns:
        True when it returned (an exception it raised is logged); False when it
        was still running at ``timeout_s``: then every Python thread's stack
        is written to stderr, and the caller should end the process without
        waiting for that thread (``os._exit``), as interpreter shutdown
        would.
    """
    failure: list[BaseException] = []

    def run() -> None:
        try:
            action()
        except Exception as exc:  # logged below, on the caller's thread
            failure.append(exc)

    worker = threading.Thread(target=run, name=what, daemon=True)
    worker.start()
    worker.join(timeout_s)
    if worker.is_alive():
        log.error(
            "%s did not finish within %g s: leaving it behind; the stacks of "
            "every thread follow",
            what,
            timeout_s,
        )
        faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
        return False
    if failure:
        log.warning("%s failed: %s", what, failure[0])
    return True


def open_error(exc: Exception, listen: Sequence[str]) -> FeedError:
    """Translate a failed ``zenoh.open`` into a feed error that says what to do.

    Args:
        exc: What zenoh raised.
        listen: The listen endpoints the session was configured with.

    Returns:
        A :class:`ListenError` naming the endpoint when a listener could not
        be created (zenoh: "Can not create a new TCP listener bound to …"),
        else a :class:`FeedError` with zenoh's message.
    """
    message = str(exc)
    if "listener" in message.lower():
        endpoint = next((e for e in listen if e in message), None)
        if endpoint is None:
            endpoint = ", ".join(listen) if listen else "(configured endpoints)"
        match = _OS_REASON.search(message)
        reason = match.group(1).strip() if match else message
        return ListenError(endpoint, reason)
    return FeedError(f"cannot open the zenoh session: {message}")


class ScenePublisher:
    """One zenoh session with the feed's three declarations.

    Args:
        zconfig: The session configuration
            (:func:`obstacle_feed.zenoh_config.build_zenoh_config`).
        cell: Key-expression cell.
        describe: Returns the describe reply (encoded
            :class:`protocol.wire.feed_description.FeedDescription`); called on a
            zenoh thread.
        listen: The listen endpoints in ``zconfig``, for error messages.

    Raises:
        ListenError: A listen endpoint is taken or cannot be bound.
        FeedError: The session cannot be opened for another reason.
    """

    def __init__(
        self,
        zconfig: zenoh.Config,
        cell: str,
        describe: Callable[[], bytes],
        listen: Sequence[str] = (),
    ) -> None:
        self.scene_key = scene_key(cell)
        self.describe_key = describe_key(cell)
        self.liveliness_key = feed_liveliness_key(cell)
        self._describe = describe
        self.queries = 0
        try:
            self._session = zenoh.open(zconfig)
        except zenoh.ZError as exc:
            raise open_error(exc, listen) from None
        try:
            self._publisher = self._session.declare_publisher(
                self.scene_key,
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.REAL_TIME,
                express=True,
            )
            self._queryable = self._session.declare_queryable(
                self.describe_key, self._on_query, complete=True
            )
            self._token = self._session.liveliness().declare_token(self.liveliness_key)
        except zenoh.ZError as exc:
            self._session.close()  # type: ignore[no-untyped-call]
            raise FeedError(f"cannot declare on zenoh: {exc}") from None
        self._closed = False

    def _on_query(self, query: zenoh.Query) -> None:
        """Answer a describe query (runs on a zenoh thread)."""
        self.queries += 1
        try:
            query.reply(self.describe_key, self._describe())
        except Exception:  # a failing reply must not kill zenoh's thread
            log.exception("describe query from %s failed", query.selector)

    def put(self, payload: bytes) -> None:
        """Publish one encoded scene."""
        self._publisher.put(payload)

    @property
    def matched(self) -> bool:
        """Whether some subscriber matches the scene key right now."""
        # The stub says bool, but it is a MatchingStatus object that is always
        # truthy (docs/architecture.md, zenoh): read its ``matching``.
        status: Any = self._publisher.matching_status
        return bool(getattr(status, "matching", status))

    def close(self, timeout_s: float = CLOSE_TIMEOUT_S) -> bool:
        """Undeclare token, queryable and publisher, then close the session.

        Returns:
            False if zenoh did not finish within ``timeout_s`` [s] (logged by
            :func:`finish_within`): the process should then exit at once.
        """
        if self._closed:
            return True
        self._closed = True
        return finish_within(self._close, timeout_s, "closing the zenoh session")

    def _close(self) -> None:
        for name, entity in (
            ("liveliness token", self._token),
            ("queryable", self._queryable),
            ("publisher", self._publisher),
        ):
            try:
                entity.undeclare()  # type: ignore[no-untyped-call]
            except zenoh.ZError as exc:
                log.warning("undeclaring the %s failed: %s", name, exc)
        self._session.close()  # type: ignore[no-untyped-call]
