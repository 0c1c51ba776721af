"""The kernels' ahead-of-time build: loaded without numba, equal to numba's JIT.

:mod:`controller.native` gives the controller the build of
``python -m controller.native_build`` (``make test`` runs it first) and falls
back to :mod:`controller.kernels` when that build is missing or stale. Here the
build is required, the fallback is exercised on a copy of the sources, and
the two backends are given the very arguments the safety layer passes on random
arms and scenes: every output, returned or written into an array, must be the
same to the bit.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller import native, native_build
from controller.safety import layer_rows
from tests.unit.controller.test_kernels import (
    ROBOTS,
    _segment_case,
    _self_collision,
    layer_case,
    layer_commands,
)

JIT = native.load(native=False)


def test_the_controller_runs_the_ahead_of_time_build_without_numba() -> None:
    assert native.BACKEND == "native", native.REASON
    code = (
        "import sys, controller.app, controller.native as n; "
        "print(n.BACKEND, 'numba' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    assert out.stdout.split() == ["native", "False"]


def _copy_sources(tmp_path: Path) -> Path:
    for name in ("kernels.py", "kernel_codes.py"):
        shutil.copy(native.DIRECTORY / name, tmp_path / name)
    shutil.copy(native.native_path(), native.native_path(tmp_path))
    shutil.copy(native.digest_path(), native.digest_path(tmp_path))
    return tmp_path


def test_a_copy_of_a_current_build_loads(tmp_path: Path) -> None:
    assert native.load(_copy_sources(tmp_path)).backend == "native"


def test_an_edited_kernel_source_makes_the_build_stale(tmp_path: Path) -> None:
    directory = _copy_sources(tmp_path)
    with open(directory / "kernels.py", "a", encoding="utf-8") as fh:
        fh.write("\n# edited\n")
    loaded = native.load(directory)
    assert loaded.backend == "jit"
    assert "stale" in loaded.reason
    assert "python -m controller.native_build" in loaded.reason


def test_no_build_or_no_digest_falls_back_and_says_why(tmp_path: Path) -> None:
    directory = _copy_sources(tmp_path)
    native.digest_path(directory).unlink()
    assert "no digest" in native.load(directory).reason
    native.native_path(directory).unlink()
    loaded = native.load(directory)
    assert (loaded.backend, "no ahead-of-time build" in loaded.reason) == ("jit", True)


def _copies(args: tuple[Any, ...]) -> tuple[Any, ...]:
    return tuple(np.copy(a) if isinstance(a, np.ndarray) else a for a in args)


def _recorded_calls(
    name: str, seed: int, closing: bool
) -> list[tuple[str, tuple[Any, ...]]]:
    """The arguments of every kernel call of one layer cycle (copies)."""
    calls: list[tuple[str, tuple[Any, ...]]] = []

    def recorder(kernel: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def record(*args: Any) -> Any:
            calls.append((kernel, _copies(args)))
            return fn(*args)

        return record

    rng = np.random.default_rng(seed)
    q, layer, scene = layer_case(name, rng)
    with pytest.MonkeyPatch.context() as mp:
        for kernel in native.EXPORTS:
            mp.setattr(native, kernel, recorder(kernel, getattr(native, kernel)))
        rows, _ = layer_rows(scene, layer.d_influence, _self_collision(name))
        desired, previous = layer_commands(name, rows, rng, closing=closing)
        result = layer.filter(q, desired, previous, rows)
        # quadprog's path builds the problem with layer_problem
        layer._filter_quadprog(q, desired, previous, rows, result.speed_cap)
    return calls


@settings(max_examples=100, deadline=None)
@given(st.sampled_from(ROBOTS), st.integers(0, 2**32 - 1), st.booleans())
def test_both_backends_compute_the_same_bits(
    name: str, seed: int, closing: bool
) -> None:
    calls = _recorded_calls(name, seed, closing)
    called = {kernel for kernel, _ in calls}
    assert called >= {"obstacle_rows", "self_pairs", "layer_filter", "layer_problem"}
    for kernel, args in calls:
        outs = []
        for backend in (native, JIT):
            copies = _copies(args)
            returned = getattr(backend, kernel)(*copies)
            outs.append((returned, copies))
        (got, got_arrays), (want, want_arrays) = outs
        np.testing.assert_array_equal(
            np.asarray(got, dtype=float), np.asarray(want, dtype=float), err_msg=kernel
        )
        for a, b in zip(got_arrays, want_arrays, strict=True):
            if isinstance(a, np.ndarray):
                np.testing.assert_array_equal(a, b, err_msg=kernel)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 7), st.integers(0, 20))
def test_both_backends_solve_the_same_qp(seed: int, n: int, r: int) -> None:
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(r, n))
    b = rng.normal(size=r)
    hi = rng.uniform(0.1, 2.0, n)
    lo = -rng.uniform(0.1, 2.0, n)
    desired = rng.normal(size=n) * 2.0
    weights = rng.uniform(0.5, 2.0, n)
    results = []
    for backend in (native, JIT):
        x = np.zeros(n)
        status = backend.box_qp(a, b, lo, hi, desired, weights, x)
        results.append((status, x))
    assert results[0][0] == results[1][0]
    np.testing.assert_array_equal(results[0][1], results[1][1])


def test_a_failed_build_warns_and_leaves_the_jit_kernels(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def no_compiler(directory: Path = native.DIRECTORY) -> Path:
        raise OSError("command 'gcc' failed: No such file or directory")

    monkeypatch.setattr(native_build, "build", no_compiler)
    assert native_build.main(["--force"]) == 0
    err = capsys.readouterr().err
    assert "the ahead-of-time build failed (OSError: command 'gcc' failed" in err
    assert "numba's JIT kernels" in err


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 9), st.integers(0, 4))
def test_both_backends_measure_the_same_scene_and_solve_the_same_gram(
    seed: int, links: int, axes: int
) -> None:
    rng = np.random.default_rng(seed)
    p0, d_l, q0, d2 = _segment_case(rng, links, axes, 2)
    l2 = np.einsum("ij,ij->i", d_l, d_l)
    inv_l2 = 1.0 / l2
    a = rng.normal(size=(min(links, 6), 6))
    b = rng.normal(size=a.shape[0])
    placements = rng.normal(size=(5, 12))
    raw = np.column_stack(
        [np.arange(axes + 2) % 3, q0, rng.normal(size=(axes + 2, 11))]
    )
    outs = []
    for backend in (native, JIT):
        x, t, d_o = (np.full((axes + 2, links), np.nan) for _ in range(3))
        backend.segment_pairs(p0, d_l, l2, inv_l2, q0, d2, x, t, d_o)
        y = np.full(a.shape[0], np.nan)
        solved = backend.gram_solve(a, b, 1e-3, np.empty((a.shape[0],) * 2), y)
        box = [np.full(links, np.nan) for _ in range(3)]
        box += [np.full((links, 3), np.nan) for _ in range(2)]
        inside = np.zeros(links, dtype=np.bool_)
        rotation = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))[0]
        count = backend.box_pairs(
            p0, d_l, q0[0], rotation, np.array([0.05, 0.1, 0.2]), *box, inside
        )
        frame = np.array([-1, 0, 3, 4] * links, dtype=np.intp)[: 2 * links]
        ends, axes_out = np.full((2 * links, 3), np.nan), np.full((links, 3), np.nan)
        backend.capsule_ends(
            placements, frame, d2[:1].repeat(2 * links, 0), ends, axes_out
        )
        table: list[np.ndarray] = [np.full((axes + 2, 3), np.nan) for _ in range(3)]
        table += [np.full(axes + 2, np.nan) for _ in range(2)]
        table += [np.full((axes + 2, links), np.nan), np.zeros(axes + 2, dtype=np.intp)]
        moving = backend.obstacle_table(raw, l2, *table)
        pairs: list[np.ndarray] = [np.full((axes + 2, 3), np.nan)]
        pairs += [np.full((axes + 2, links), np.nan) for _ in range(4)]
        backend.obstacle_pairs(
            p0, d_l, l2, inv_l2, q0, d2, q0[::-1].copy(), 0.01, table[5], *pairs
        )
        ratio = backend.progress_ratio(
            placements[:, :6].T.copy(), l2[:1].repeat(5), q0[0], q0[1], q0[-1],
            2.0, 0.005,
        )  # fmt: skip
        basis = np.full((12, 5), np.nan)
        backend.rate_basis(placements[:, :6].T.copy(), basis)
        outs.append((
            x, t, d_o, solved, y, count, inside, *box, ends, axes_out, moving,
            *table, *pairs, ratio, basis,
        ))  # fmt: skip
    for got, want in zip(*outs, strict=True):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
