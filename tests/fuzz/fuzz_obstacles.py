"""Coverage-guided fuzzing of the obstacle decoders (scene and feed description).

Any input: :func:`~protocol.wire.obstacles.decode_scene` and
:func:`~protocol.wire.feed_description.decode_description` either raise
:class:`~protocol.wire.obstacles.ObstacleSchemaError` or return a value whose
invariants hold (tests/support/hostile.py ``check_scene``). Seeds are valid
scenes of every shape, a few hostile ones, and a feed description.
"""

from __future__ import annotations

import math
import random
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # run as a script

from tests.fuzz.harness import instrumented, main

with instrumented(["protocol", "msgpack"]):
    import msgpack

    from protocol.wire.feed_description import (
        FeedDescription,
        decode_description,
        encode_description,
    )
    from protocol.wire.obstacles import (
        SIZE_FIELDS,
        Obstacle,
        ObstacleSchemaError,
        Scene,
        Shape,
        decode_scene,
        encode_scene,
    )
    from tests.support.hostile import check_scene


def test_one_input(data: bytes) -> None:
    """One fuzz case; raises on a contract violation."""
    try:
        scene = decode_scene(data)
    except ObstacleSchemaError:
        pass
    else:
        check_scene(scene)
    try:
        description = decode_description(data)
    except ObstacleSchemaError:
        return
    assert decode_description(encode_description(description)) == description
    if description.scene is not None:
        check_scene(description.scene)


def _scene(rng: random.Random, n: int) -> Scene:
    obstacles = []
    for oid in range(n):
        shape = rng.choice(list(Shape))
        q = [rng.uniform(-1, 1) for _ in range(4)]
        norm = math.sqrt(sum(x * x for x in q)) or 1.0
        x, y, z, w = (v / norm for v in q) if norm > 0.1 else (0.0, 0.0, 0.0, 1.0)
        obstacles.append(
            Obstacle(
                oid,
                shape,
                (rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(0, 2)),
                (x, y, z, w),
                tuple(rng.uniform(0.01, 0.3) for _ in SIZE_FIELDS[shape]),
                (rng.uniform(-1, 1), 0.0, 0.0),
            )
        )
    return Scene(
        rng.randrange(2**32),
        rng.randrange(2**63),
        rng.random(),
        tuple(obstacles),
        "fuzz",
    )


def seeds() -> list[bytes]:
    """Valid scenes (0-12 obstacles), hostile variants, a feed description."""
    rng = random.Random(7)
    out = [encode_scene(_scene(rng, n)) for n in (0, 1, 2, 3, 6, 12)]
    doc = msgpack.unpackb(out[2], raw=False)
    for key, bad in (("v", True), ("t", math.nan), ("seq", -1), ("src", b"x")):
        out.append(msgpack.packb({**doc, key: bad}, use_bin_type=True))
    scene = _scene(rng, 2)
    out.append(encode_description(FeedDescription("case2", 100.0, 0, 5.0, 0, scene)))
    return out


if __name__ == "__main__":
    main(test_one_input, seeds)
