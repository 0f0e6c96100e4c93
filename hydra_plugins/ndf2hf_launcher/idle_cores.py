"""When a parallel sweep's workers start taking jobs: once this machine has a core to spare.

A serial sweep of short jobs keeps two cores busy already: the job runs in the parent and its
figures are drawn beside it, in the figure drawer. A worker then gains nothing, and it still
costs CPU before its first job ends: its copy-on-write pages, and its own drawer's first figures.
That is about 0.3-0.5 CPU-s here, so 8 short jobs ran slower in parallel than in series. Long
single-threaded jobs leave a core idle, and a worker there nearly halves the sweep.

So with ``hydra.launcher.join=idle`` (the default) a worker waits until the machine has had at
least :data:`IDLE_CORES` cores idle over the last :data:`WINDOW_S`. It looks at the CPU times of
the whole machine (``/proc/stat``), so other programs' load counts too. Once it has joined it takes
jobs to the end of the sweep. The next worker waits for a new window, which starts after the
join, when the worker's own load shows. ``join=start`` makes the workers take jobs at once. That
is also the behaviour wherever ``/proc/stat`` cannot be read.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable

#: Idle cores, averaged over :data:`WINDOW_S`, at which a worker joins.
IDLE_CORES = 0.5
#: Seconds of CPU times a worker's join is judged on.
WINDOW_S = 0.1
#: Seconds between two readings of the CPU times.
POLL_S = 0.025
PROC_STAT = "/proc/stat"
#: Seconds of solve left that make the parent's running job a long one: a worker may join while
#: it runs. A sweep whose ``time_budget_s`` is at least this long has its workers join at once.
LONG_JOB_S = 0.3
#: Seconds after which the parent's running job counts as long, whatever its solve says.
LONG_RUN_S = 1.0
#: CPU seconds a worker costs before it earns anything: its copy-on-write pages, its first job's
#: kernels and imports, its figure drawer's first figures (measured here: 0.6-1.0 CPU-s more for
#: 8 short jobs in parallel than in series).
START_CPU_S = 0.5


def read_cpu_times(path: str = PROC_STAT) -> tuple[float, float, int] | None:
    """``(idle, total, cpus)``: the machine's idle and total CPU time in ticks, summed over its CPUs
    (idle includes I/O wait), and the number of CPUs. None where ``path`` cannot be read (not Linux)."""
    try:
        with open(path) as f:
            lines = f.read().splitlines()
        fields = [float(v) for v in lines[0].split()[1:9]]  # user nice system idle iowait irq softirq steal
        cpus = sum(1 for line in lines[1:] if line.startswith("cpu"))
    except (OSError, ValueError, IndexError):
        return None
    if len(fields) < 5 or cpus < 1:
        return None
    return fields[3] + fields[4], sum(fields), cpus


class JoinGate:
    """Where a parallel sweep's workers wait until the machine has a core to spare.

    :meth:`wait` blocks one worker slot at a time. It returns True once the idle cores, averaged
    over the last ``window_s``, reach ``idle_cores``. It returns False once ``give_up()`` is true,
    for example when no job is left or the sweep was interrupted. ``read``, ``clock`` and ``sleep``
    are for tests."""

    def __init__(self, *, idle_cores: float = IDLE_CORES, window_s: float = WINDOW_S, poll_s: float = POLL_S,
                 read: Callable[[], tuple[float, float, int] | None] = read_cpu_times,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], object] = time.sleep) -> None:
        self.idle_cores = float(idle_cores)
        self.window_s = float(window_s)
        self.poll_s = float(poll_s)
        self._read, self._clock, self._sleep = read, clock, sleep
        self._lock = threading.Lock()
        self._t0 = clock()
        #: ``(seconds since the gate was made, idle cores over the window)`` of each join, in order
        self.joins: list[tuple[float, float | None]] = []
        #: the idle cores of the last full window seen, or None before one
        self.last_idle: float | None = None

    @property
    def available(self) -> bool:
        """Whether this machine's CPU times can be read (else :meth:`wait` opens at once)."""
        return self._read() is not None

    def wait(self, give_up: Callable[[], bool],
             judge: Callable[[float, float, float], bool] = lambda start, now, idle: True,
             at_once: Callable[[float], bool] = lambda now: False) -> bool:
        """Block until a worker should join (True) or ``give_up()`` is true (False). A window from
        ``start`` to ``now`` (this gate's clock) with ``idle`` cores idle over it lets a worker
        join only if ``judge(start, now, idle)`` too: the caller may know that the window shows
        nothing of the sweep's steady state yet, or that too little of the sweep is left.
        ``at_once(now)`` true lets it join without a window (the caller knows a core will be free
        a while: the parent runs a long job)."""
        with self._lock:
            first = self._read()
            if first is None:  # nothing to judge by: join at once, as with join=start
                if give_up():
                    return False
                self.joins.append((self._clock() - self._t0, None))
                return True
            samples = deque([(self._clock(), first)])
            while not give_up():
                self._sleep(self.poll_s)
                now = self._clock()
                if at_once(now):
                    self.joins.append((now - self._t0, None))
                    return True
                reading = self._read()
                if reading is None:
                    continue
                samples.append((now, reading))
                while len(samples) > 2 and now - samples[1][0] >= self.window_s:
                    samples.popleft()  # keep the window at least window_s long
                t_start, (idle0, total0, _) = samples[0]
                idle1, total1, cpus = reading
                if now - t_start < self.window_s or total1 <= total0:
                    continue
                self.last_idle = (idle1 - idle0) / (total1 - total0) * cpus
                if self.last_idle >= self.idle_cores and judge(t_start, now, self.last_idle):
                    self.joins.append((now - self._t0, self.last_idle))
                    return True
            return False


class ParentPace:
    """The parent process's jobs so far, and whether a worker's join pays: :meth:`long_job` and
    :meth:`worth`, the launcher's ``at_once`` and ``judge`` for :meth:`JoinGate.wait`. Times are
    ``time.monotonic()`` seconds."""

    def __init__(self) -> None:
        self.started: float | None = None  # when the running (or last) job began
        self.first_end: float | None = None
        self.seconds = 0.0  # of the jobs done
        self.n_done = 0

    def job_started(self, t: float) -> None:
        self.started = t

    def job_ended(self, t: float) -> None:
        self.seconds += t - self.started
        self.n_done += 1
        if self.first_end is None:
            self.first_end = t

    def long_job(self, now: float, *, solve_ends: float | None) -> bool:
        """Whether the parent runs a long job at ``now``, its running solve due to end at
        ``solve_ends`` (None: not known): that solve has :data:`LONG_JOB_S` or more left, or the
        job has run :data:`LONG_RUN_S`. A worker then joins at once: a core is free that long."""
        return self.started is not None and ((solve_ends is not None and solve_ends - now >= LONG_JOB_S)
                                             or now - self.started >= LONG_RUN_S)

    def worth(self, start: float, now: float, idle: float, *, n_left: int) -> bool:
        """Whether a worker should join, the machine having had ``idle`` cores idle from ``start``
        to ``now``, with ``n_left`` jobs not yet taken. The first job's load tells nothing,
        because its figures go to the drawer only as it ends. After it, a worker joins when the
        idle CPU it can expect to use, over the jobs left at the parent's pace, is more than its
        start costs (:data:`START_CPU_S`)."""
        if self.first_end is None or start < self.first_end:
            return False
        return idle * n_left * self.seconds / self.n_done >= START_CPU_S
