"""When a parallel sweep's workers join (hydra_plugins/ndf2hf_launcher/idle_cores.py): the machine's
idle cores read from /proc/stat, a worker let in only once a full window had enough of them idle
and the launcher judged the window worth it, and the first job's time budget read from the sweep.

Each test drives the gate with made-up CPU times and a made-up clock, so the load of the machine
running the tests does not matter.
"""

import pytest

from hydra_plugins.ndf2hf_launcher.idle_cores import LONG_JOB_S, LONG_RUN_S, START_CPU_S, JoinGate, ParentPace, read_cpu_times
from hydra_plugins.ndf2hf_launcher.parallel_launcher import _time_budget, _who_ran


def test_cpu_times_are_read_from_proc_stat(tmp_path):
    stat = tmp_path / "stat"
    stat.write_text("cpu  100 5 50 800 20 1 2 3 0 0\ncpu0 50 2 25 400 10 0 1 1 0 0\ncpu1 50 3 25 400 10 1 1 2 0 0\n"
                    "intr 12345\nctxt 999\n")
    assert read_cpu_times(str(stat)) == (820.0, 981.0, 2)  # idle + iowait, the first 8 fields, 2 CPUs
    assert read_cpu_times(str(tmp_path / "missing")) is None
    stat.write_text("garbage\n")
    assert read_cpu_times(str(stat)) is None


class FakeMachine:
    """CPU times that advance by ``idle_cores`` idle cores of ``cpus`` at each sleep of the gate."""

    def __init__(self, idle_cores, cpus=2, ticks_per_s=100.0):
        self.t, self.idle, self.total = 0.0, 0.0, 0.0
        self.idle_cores, self.cpus, self.hz = idle_cores, cpus, ticks_per_s
        self.reads = 0

    def read(self):
        self.reads += 1
        return self.idle, self.total, self.cpus

    def clock(self):
        return self.t

    def sleep(self, dt):
        rate = self.idle_cores(self.t) if callable(self.idle_cores) else self.idle_cores
        self.t += dt
        self.idle += rate * dt * self.hz
        self.total += self.cpus * dt * self.hz

    def gate(self, **kw):
        return JoinGate(read=self.read, clock=self.clock, sleep=self.sleep, **kw)


def test_a_worker_joins_once_a_full_window_had_half_a_core_idle():
    m = FakeMachine(lambda t: 0.1 if t < 1.0 else 0.9)  # busy for a second, then a core nearly free
    gate = m.gate(window_s=0.1, poll_s=0.025)
    assert gate.wait(lambda: m.t > 10)
    (t, idle), = gate.joins
    assert 1.0 < t <= 1.0 + 0.1 + 0.025 + 1e-9  # at most a window (and a look) after the core came free
    assert 0.5 <= idle <= 0.9 + 1e-9  # the window's mean: part busy, part free


def test_a_busy_machine_lets_no_worker_in_and_the_gate_gives_up_when_told():
    m = FakeMachine(0.3)  # 0.3 cores idle: below half a core
    gate = m.gate(window_s=0.1, poll_s=0.025)
    assert not gate.wait(lambda: m.t >= 2.0)
    assert gate.joins == [] and gate.last_idle == pytest.approx(0.3, abs=0.05)


def test_the_launchers_judgement_holds_a_worker_back_until_it_says_so():
    m = FakeMachine(1.0)  # a core idle all along
    seen = []

    def judge(start, now, idle):
        seen.append((start, now, idle))
        return start >= 0.5  # say, the parent's first job ended at 0.5 s: only later windows count

    gate = m.gate(window_s=0.1, poll_s=0.025)
    assert gate.wait(lambda: m.t > 10, judge)
    assert 0.5 <= gate.joins[0][0] <= 0.5 + 0.1 + 0.05
    assert all(now - start >= 0.1 - 1e-9 for start, now, _ in seen)  # only full windows are judged
    assert all(idle >= 0.5 for _, _, idle in seen)  # and only those with a core to spare


def test_workers_join_one_window_after_another():
    m = FakeMachine(1.5, cpus=4)
    gate = m.gate(window_s=0.1, poll_s=0.025)
    assert gate.wait(lambda: False) and gate.wait(lambda: False)
    (t1, _), (t2, _) = gate.joins
    assert t2 - t1 >= 0.1 - 1e-9  # the second worker judged on a new window, after the first joined


def test_without_cpu_times_a_worker_joins_at_once():
    gate = JoinGate(read=lambda: None, sleep=lambda dt: pytest.fail("the gate waited"))
    assert not gate.available
    assert gate.wait(lambda: False) and gate.joins[0][1] is None
    assert not gate.wait(lambda: True)  # nothing left: no join


def test_the_first_jobs_time_budget_is_read_from_its_overrides_or_the_sweep():
    from omegaconf import OmegaConf

    sweep = OmegaConf.create({"time_budget_s": 1.5, "seed": 0})
    assert _time_budget(sweep, ["seed=1"]) == 1.5
    assert _time_budget(sweep, ["seed=1", "time_budget_s=0.2"]) == 0.2  # a swept budget: the job's own
    assert _time_budget(OmegaConf.create({"time_budget_s": None}), ["seed=1"]) is None
    assert _time_budget(OmegaConf.create({}), ["time_budget_s=null"]) is None
    assert _time_budget(OmegaConf.create({}), ["time_budget_s=soon"]) is None


def test_the_sweeps_last_line_says_who_ran_what_and_why():
    gate = JoinGate(read=lambda: None)
    assert _who_ran([3, 5], None) == "3 jobs in this process, 5 in 1 worker"
    gate.joins.append((0.31, 0.93))
    assert _who_ran([3, 5], gate) == "3 jobs in this process, 5 in 1 worker; joined 0.3 s in (0.93 cores idle)"
    busy = JoinGate(read=lambda: None)
    busy.last_idle = 0.12
    line = _who_ran([8, 0], busy)
    assert line.startswith("8 jobs in this process, 0 in 1 worker: no worker joined") and "0.12 cores idle" in line
    assert "join=start" in line


def test_a_worker_joins_beside_a_long_job_and_after_short_ones_only_if_enough_is_left():
    pace = ParentPace()
    assert not pace.long_job(0.1, solve_ends=None) and not pace.worth(0.0, 0.1, 1.0, n_left=7)  # nothing run yet
    pace.job_started(0.0)
    # the first job: its load says nothing of the sweep, unless it is a long one
    assert not pace.long_job(0.1, solve_ends=0.102) and not pace.worth(0.0, 0.1, 1.0, n_left=7)  # its solve nearly done
    assert pace.long_job(0.1, solve_ends=0.1 + LONG_JOB_S)  # a long solve ahead
    assert pace.long_job(LONG_RUN_S, solve_ends=None)  # run long already
    pace.job_ended(0.2)  # a short first job: 0.2 s
    assert not pace.worth(0.15, 0.25, 1.0, n_left=7)  # a window begun before its end
    # after it: 7 jobs left at 0.2 s each, so 1.4 s of the parent's pace
    assert pace.worth(0.2, 0.3, START_CPU_S / 1.4 + 0.01, n_left=7)
    assert not pace.worth(0.2, 0.3, START_CPU_S / 1.4 - 0.01, n_left=7)
    assert not pace.worth(0.2, 0.3, 1.0, n_left=1)  # one short job left: not worth a start
    pace.job_started(0.3)  # a long job later in the sweep (a mixed one): a worker joins beside it
    assert pace.long_job(0.5, solve_ends=0.5 + 2 * LONG_JOB_S)


def test_a_worker_joins_at_once_beside_a_long_job_whatever_the_window():
    m = FakeMachine(0.0)  # the other core busy too (say, the drawer still starting)
    gate = m.gate(window_s=0.1, poll_s=0.025)
    assert gate.wait(lambda: False, at_once=lambda now: now >= 0.05)
    assert gate.joins == [(pytest.approx(0.05), None)]
    assert "joined 0.1 s in (beside a long job)" in _who_ran([4, 4], gate)
