"""The soak: the whole loop for minutes on moving obstacles, with a stall probe.

``python -m deploy.soak [--duration 600] [--scenario moving_crowd]
[--transport tcp] [--out DIR] [--sample-interval 10]``

Theory of operation
-------------------
1. :mod:`deploy.stallprobe` starts first (threshold 1 ms here, so that it also
   sees the scheduling hiccups of a loaded 2-core VM, not only its 10-50 ms
   stalls) and runs until the launcher is done.
2. :func:`deploy.launcher.launch` runs emulator, feed and controller on the
   scenario (default ``moving_crowd``: six obstacles on periodic and looping
   paths round a held TCP, 10 min; a longer ``--duration`` keeps them moving:
   periodic and looping motions never end) with its run directory at
   ``<soak>/run``. In its ``while_running`` hook ``Sampler`` reads VmRSS
   (``/proc/<pid>/status``) and the open file descriptors (``/proc/<pid>/fd``) of
   every process (emulator, feed, controller, probe) when the hook is entered,
   at ``warmup_s`` into the scenario (the *start* sample: every process has
   imported, connected and allocated by then), every ``sample_interval_s``, and
   1 s before the scenario's end (the *end* sample: the controller is still in
   its loop), then waits for the controller to exit
   (:mod:`deploy.soak.sampling`). The controller's status line goes through,
   with the probe's stall count appended.
3. Attribution (:func:`deploy.soak.analysis.attribute`): a deadline miss is a
   cycle with ``compute_us`` > 2000 or ``skipped`` > 0 (the controller's own
   definition). Its interval runs from the previous state's arrival to this
   cycle's command (``[r_i - period_i, r_i + compute_i]``). A probe stall
   woken at ``w``,
   ``L`` late, covers ``[w - L - probe period, w]`` (the probe slept since its
   previous wake-up, so the stall began somewhere in there). A miss whose
   interval, widened by ``window_ms`` (5 ms) on each side, overlaps a stall
   interval happened *during a machine stall*. Of the rest, a miss during
   which the controller's main thread spent ``CONTENTION_MS`` (1 ms) or more
   runnable without a CPU (its run-queue wait in ``/proc/<pid>/schedstat``,
   read at ~1 kHz by :class:`~deploy.soak.sampling.RunqueueSampler`, interval
   widened by 1 ms)
   happened *during CPU contention*: another process had both cores, which
   a sleeping probe does not see (the scheduler favours a waking sleeper over
   a busy thread). Every other miss is *ours*. Stalls shorter than the
   probe's threshold and waits under 1 ms are not seen, so the attribution
   errs against the program.
4. Cycle instants: ``cycles.npz``'s ``wall_s`` (the wall clock when the
   command went out) less ``compute_us`` places each state's arrival on the
   probe's clock (:func:`deploy.soak.analysis.cycle_instants_ns`). A log
   without ``wall_s`` (older runs) is rebuilt instead: ``period_us`` is the
   exact monotonic difference between consecutive state
   arrivals (row 0: 0) and ``t[0]`` is how late the first cycle was after the
   shared start instant (the controller measures it on the wall clock), so
   ``r_i = start_at - (wall - mono) + t[0] + sum(period_us[:i+1])``: exact
   differences, one anchor good to a few µs. (The task time ``t`` itself will
   not do: it runs on the robot's cycles, which drop behind the wall clock by
   every tick an emulator overrun skips.) A ``received_mono_s`` column, if the
   controller ever records it, is used instead.
5. ``<soak>/summary.json``, ``soak.png`` (latency histograms, RSS and fds over
   time, misses and stalls over time: :mod:`deploy.soak.plot`) and
   ``runs/soak/latest``.

Verdict (:func:`deploy.soak.summary.verdict`): fail on any lost or reordered
command, any contact (ground truth), any open-fd growth between start and end
samples, RSS growth over :data:`~deploy.soak.summary.RSS_GROWTH_LIMIT_KIB`,
obstacle data stale for more than :data:`~deploy.soak.summary.STALE_SHARE_LIMIT`
of the cycles (the arm was held, not dodging), a non-zero exit code, or an
interrupted run.
Timing (misses, latency) is reported, never judged: on a shared VM it measures
the machine as much as the program.

Modules: :mod:`~deploy.soak.analysis` (misses, attribution, histograms; pure),
:mod:`~deploy.soak.sampling` (/proc readers and the sampler hook),
:mod:`~deploy.soak.summary` (summary sections and the verdict),
:mod:`~deploy.soak.plot` (``soak.png``), :mod:`~deploy.soak.run`
(:func:`run_soak`) and :mod:`~deploy.soak.cli` (the command line).
"""

from deploy.soak.cli import main
from deploy.soak.run import SoakOptions, run_soak

__all__ = ["SoakOptions", "main", "run_soak"]
