"""The simulation core: the run owns its state, each run of a batch its own steps, segments made as the run goes, and
a stall that is a typed exception whatever the interpreter's flags."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import torch

import aac_torch as aac
from aac_torch.simulation import _segments, simulate


def _experiment(*overrides):
    return aac.build(aac.compose(*overrides))


def _simulate(experiment, **kwargs):
    torch.set_default_dtype(experiment.dtype)
    return simulate(experiment.system, experiment.x0, experiment.t_final, experiment.dt_sample, experiment.solver,
                    limits=experiment.limits, **kwargs)


def _final(result):
    return torch.cat([result.final_state.x, result.final_state.Wc, result.final_state.theta_hat], dim=1)


def test_two_simulations_of_one_system_interleaved_give_what_each_gives_alone():
    """The history stack, the frozen runs and the counters are the run's, not the system's: a second simulation of
    the same ClosedLoop started in the middle of the first (from its live callback) changes neither."""
    first, second = _experiment("t_final=3"), _experiment("t_final=3", "batch.size=3", "seed=4")
    second.system = first.system  # the same module; its own initial states
    alone_first, alone_second = _simulate(first), _simulate(second)
    nested = []

    def start_the_other(samples):
        if not nested:
            nested.append(_simulate(second))

    interleaved = _simulate(first, callbacks=[start_the_other])
    assert len(nested) == 1
    for together, alone in ((interleaved, alone_first), (nested[0], alone_second)):
        assert together.nfe == alone.nfe and together.status == alone.status == "ok"
        torch.testing.assert_close(_final(together), _final(alone), rtol=0, atol=0)
        assert torch.equal(together.stack.information, alone.stack.information)


def test_a_batch_member_takes_the_steps_it_takes_alone():
    """Even beside members that run away and are frozen: their freezing restarts no one else."""
    batch = _experiment("t_final=10", "batch.size=12", "batch.spread=0.6", "seed=3")
    together = _simulate(batch)
    finished = [run for run, status in enumerate(together.run_status) if status == "ok"]
    assert 3 <= len(finished) < 12  # some diverged
    for run in finished[:3]:
        alone = _experiment("t_final=10")
        alone.x0 = batch.x0[run:run + 1]
        result = _simulate(alone)
        assert result.accepted_steps == [together.accepted_steps[run]]
        torch.testing.assert_close(_final(result)[0], _final(together)[run], rtol=1e-10, atol=1e-12)


def test_the_shared_step_solver_is_still_one_option_away():
    per_run = _simulate(_experiment("t_final=2", "batch.size=4"))
    shared = _simulate(_experiment("t_final=2", "batch.size=4", "solver.per_run=false"))
    assert per_run.accepted_steps is not None and shared.accepted_steps is None
    torch.testing.assert_close(_final(per_run), _final(shared), rtol=0, atol=1e-5)  # both within the tolerances


def _segments_by_definition(t_end, dt_stack, dt_sample, offsets):
    """Every segment from the whole horizon's grids at once (what the lazy plan replaced)."""
    grid = lambda step: np.round(step * np.arange(int(math.floor(t_end / step + 1e-9)) + 1), 12)  # noqa: E731
    recordings = grid(dt_stack)[1:]
    bounds = np.union1d(recordings, [0.0, t_end])
    samples = grid(dt_sample)
    for a, b in zip(bounds[:-1], bounds[1:]):
        recording = b in recordings
        stencil = np.round(b - offsets.max() + offsets, 12) if recording else np.empty(0)
        inside = samples[(samples > a) & (samples <= b)]
        yield float(a), float(b), np.unique(np.concatenate([[b], inside, stencil])).tolist(), inside.size, recording


@pytest.mark.parametrize("t_end, dt_stack, dt_sample, offsets", [
    (20.0, 0.1, 0.01, [-1e-3, 0.0, 1e-3]), (2.05, 0.1, 0.01, [-1e-3, 0.0, 1e-3]), (0.05, 0.1, 0.01, [0.0]),
    (3.0, 0.3, 0.07, [-2e-3, -1e-3, 0.0, 1e-3, 2e-3]), (60.0, 0.1, 0.01, [-1e-3, 0.0])])
def test_the_segments_made_as_the_run_goes_are_those_of_the_whole_grid(t_end, dt_stack, dt_sample, offsets):
    offsets = np.asarray(offsets)
    lazy = [(s.a, s.b, s.request, s.samples, s.record_at is not None)
            for s in _segments(t_end, dt_stack, dt_sample, offsets)]
    assert lazy == list(_segments_by_definition(t_end, dt_stack, dt_sample, offsets))


def test_the_plan_of_a_long_run_is_made_one_segment_at_a_time():
    plan = _segments(1.0e9, 0.1, 0.01, np.asarray([-1e-3, 0.0, 1e-3]))  # ten billion segments: only lazily
    first = next(plan)
    assert (first.a, first.b, first.samples) == (0.0, 0.1, 10)


@pytest.mark.parametrize("overrides", [[], ["solver.continued=false"]], ids=["per-run", "odeint"])
def test_a_stall_is_a_diverged_run_even_under_python_O(tmp_path, overrides):
    """python -O strips assert statements: a stall must not rest on them."""
    process = subprocess.run([sys.executable, "-O", "-m", "aac_torch", "solver.options.max_num_steps=5", "t_final=1",
                              "output.figures=false", "output.tensorboard=false", *overrides],
                             cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert process.returncode == 3, process.stdout + process.stderr
    (metrics_file,) = tmp_path.glob("runs/*/*/metrics.json")
    metrics = json.loads(metrics_file.read_text())
    assert metrics["status"] == "diverged" and "stalled" in metrics["message"]


def test_a_member_the_solver_stalls_on_diverges_alone_and_holds_its_state():
    """A member driven to blow up within a segment: the per-run solver stalls on it alone, it is frozen where its
    segment began, and the others finish."""
    experiment = _experiment("t_final=2", "batch.size=3", "solver.options.max_num_steps=200",
                             "limits.error_ratio=1e9", "limits.state=1e12")
    experiment.system.actor.initial_weights[:] = 10.0
    x0 = experiment.x0.clone()
    x0[1] = torch.tensor([200.0, -150.0, 3.0])  # far out: the laws' rates grow like its square
    experiment.x0 = x0
    result = _simulate(experiment)
    assert result.run_status == ["ok", "diverged", "ok"], result.message
    (event,) = result.divergence
    assert event["run"] == 1 and "solver stalled" in event["quantities"][0], event
    frozen_at = event["time"]
    later = result.samples["t"] > frozen_at + 0.1
    held = result.samples["x"][1, later]
    assert torch.equal(held, held[:1].expand_as(held))  # frozen: the same state at every later sample


def test_windows_of_segments_change_no_run(monkeypatch):
    """The per-run solver integrates a batch through several segments at once while no stack changes; a member
    whose stack changes mid-window is taken again from there. Same steps, states and stacks as one segment at a
    time."""
    from aac_torch import simulation

    overrides = ("t_final=6", "batch=monte_carlo", "batch.size=24", "seed=5")
    windowed = _simulate(_experiment(*overrides))
    monkeypatch.setattr(simulation, "_WINDOW_SEGMENTS", 1)
    one_at_a_time = _simulate(_experiment(*overrides))
    assert windowed.run_status == one_at_a_time.run_status
    assert windowed.accepted_steps == one_at_a_time.accepted_steps
    assert torch.equal(windowed.stack.replacements, one_at_a_time.stack.replacements)
    assert int(windowed.stack.replacements.sum()) > 0  # stacks did change mid-run
    torch.testing.assert_close(_final(windowed), _final(one_at_a_time), rtol=1e-12, atol=1e-14)
    assert windowed.nfe < one_at_a_time.nfe


def test_the_window_cap_stays_finite_however_calm_the_run():
    from aac_torch.simulation import _WINDOW_SEGMENTS, _window_cap

    assert _window_cap(1e3, 1.0) == 1  # a change at every segment: one at a time
    assert _window_cap(1e3, 0.0) == _window_cap(1e3, 1e-320) == _WINDOW_SEGMENTS  # 6750 calm segments: 0.9^6750
    assert _window_cap(1e9, 0.0) == 1  # a segment beyond the memory cap: still one


def test_a_sample_buffer_interrupted_while_evaluating_keeps_its_instants():
    """Ctrl-C during an evaluation of the buffered samples: the instants stay waiting, and the run's last flush
    (after the interrupt) evaluates them whole."""
    from aac_torch.closed_loop import State
    from aac_torch.simulation import RunState, _SampleBuffer

    experiment = _experiment("t_final=1")
    system = experiment.system
    run = RunState.start(system, 1, experiment.x0.device)
    state = system.initial_state(experiment.x0)
    emitted, calls = [], []

    def evaluate(times, states, lambda_min):
        calls.append(len(times))
        if len(calls) == 1:
            raise KeyboardInterrupt
        return {"t": times}

    buffer = _SampleBuffer(system, run, emitted.append, size=4, evaluate=evaluate)
    instants = State(*(part[None].expand(2, *part.shape) for part in state))
    buffer.add(np.array([0.1, 0.2]), instants)
    with pytest.raises(KeyboardInterrupt):
        buffer.add(np.array([0.3, 0.4]), instants)  # the fourth instant: an evaluation, interrupted
    assert buffer.count == 4
    buffer.flush()
    assert calls == [4, 4] and buffer.count == 0
    assert emitted[0]["t"].tolist() == pytest.approx([0.1, 0.2, 0.3, 0.4])


@pytest.mark.parametrize("period", [0.02, 0.1, 0.3, 2.0, 1e300])
def test_a_sampled_data_controllers_instants_end_segments(period):
    """Segments end at every recording time and every sampling instant k T; the stencil belongs to recordings only,
    and a resumed run that starts at a sampling instant between two recordings starts there."""
    from aac_torch.simulation import _segments

    segments = list(_segments(1.0, 0.1, 0.01, np.array([-1e-3, 0.0, 1e-3]), period=period))
    ends = [segment.b for segment in segments]
    expected = sorted({round(0.1 * k, 12) for k in range(1, 11)} | {round(period * k, 12)
                                                                    for k in range(1, int(1 / period + 1e-9) + 1)})
    assert ends == pytest.approx(expected, abs=1e-12)
    assert [segment.a for segment in segments[1:]] == ends[:-1]
    for segment in segments:  # (a period longer than the run: no instant but t = 0; 1e300 held at every segment)
        assert segment.hold == (abs(segment.b / period - round(segment.b / period)) < 1e-9 and segment.b >= period)
        assert (segment.record_at is not None) == (abs(segment.b / 0.1 - round(segment.b / 0.1)) < 1e-9)
    if period < 0.1:
        resumed = list(_segments(1.0, 0.1, 0.01, np.array([-1e-3, 0.0, 1e-3]), t_start=0.44, period=period))
        assert resumed[0].a == 0.44 and [s.b for s in resumed] == [b for b in ends if b > 0.44]


@pytest.mark.parametrize("overrides", [("t_final=8", "batch=monte_carlo", "batch.size=24", "seed=5"),
                                       ("t_final=14", "batch.size=40", "seed=2")],
                         ids=["stacks-swap-mid-window", "members-run-away"])
def test_runs_that_settle_their_own_segment_ends_match_the_loop_that_settles_all_at_once(monkeypatch, overrides):
    """Within a window each run of a batch settles its own segment ends as it reaches them (divergence, freeze,
    the stack's offer, a restart where it took the point), instead of every run at each end together: the same
    steps, stacks, divergences and states, to rounding (the candidate's probe is evaluated at a vector of times
    where runs are at different ends, at one 0-d time otherwise)."""
    from aac_torch import simulation

    settled = []
    own = simulation._Simulation.settle_runs
    monkeypatch.setattr(simulation._Simulation, "settle_runs",
                        lambda self, *args: settled.append(len(args[3])) or own(self, *args))
    each_its_own = _simulate(_experiment(*overrides))
    assert len(settled) > 10 and min(settled) < max(settled)  # runs did reach their ends apart
    monkeypatch.setattr(simulation, "_OWN_ENDS", False)
    all_at_once = _simulate(_experiment(*overrides))
    assert each_its_own.run_status == all_at_once.run_status
    assert each_its_own.accepted_steps == all_at_once.accepted_steps
    assert torch.equal(each_its_own.stack.replacements, all_at_once.stack.replacements)
    assert int(each_its_own.stack.replacements.sum()) > 0
    assert [(e["run"], e["time"], e["quantities"]) for e in each_its_own.divergence] == \
        [(e["run"], e["time"], e["quantities"]) for e in all_at_once.divergence]
    if "batch.size=40" in overrides:
        assert each_its_own.divergence  # some members ran away and were frozen
    torch.testing.assert_close(_final(each_its_own), _final(all_at_once), rtol=1e-10, atol=1e-12)
    for key, value in all_at_once.samples.items():
        torch.testing.assert_close(each_its_own.samples[key], value, rtol=1e-8, atol=1e-10, equal_nan=True, msg=key)
    assert each_its_own.nfe < all_at_once.nfe


@pytest.mark.parametrize("cause", ["stall", "forced", "forced-at-every-last-segment"])
def test_a_window_whose_runs_settle_their_own_ends_goes_one_segment_at_a_time_after_a_stall(monkeypatch, cause):
    """A stall inside such a window (or any other reason to resynchronise, here forced, once or at every window's
    last segment) takes the window again one segment at a time from its start, with the stacks, frozen runs and
    solver as they were there: the result is the synchronous loop's."""
    from aac_torch import simulation

    overrides = ("t_final=10", "batch.size=40", "seed=2", "solver.options.max_num_steps=40",
                 "limits.error_ratio=1000")  # run 24 turns stiff and stalls at 7.4 s
    fallbacks = []
    integrate = simulation._Simulation.integrate_settling

    def counted(self, *args):
        result = integrate(self, *args)
        fallbacks.append(result is None)
        return result

    monkeypatch.setattr(simulation._Simulation, "integrate_settling", counted)
    if cause.startswith("forced"):
        calls, settle = [], simulation._Simulation.settle_runs

        def forced(self, tables, lambda_min, events, runs, j, light):
            calls.append(None)
            last = len(tables.checked) - 1
            if len(calls) == 30 if cause == "forced" else bool((j == last).any()):
                raise simulation._Resync
            return settle(self, tables, lambda_min, events, runs, j, light)

        monkeypatch.setattr(simulation._Simulation, "settle_runs", forced)
    own = _simulate(_experiment(*overrides))
    assert any(fallbacks) and (cause == "forced-at-every-last-segment" or not all(fallbacks))
    monkeypatch.setattr(simulation, "_OWN_ENDS", False)
    synchronous = _simulate(_experiment(*overrides))
    assert [(e["run"], e["time"], e["quantities"]) for e in own.divergence] == \
        [(e["run"], e["time"], e["quantities"]) for e in synchronous.divergence]
    assert any("solver stalled" in q for e in own.divergence for q in e["quantities"])
    assert own.run_status == synchronous.run_status and own.accepted_steps == synchronous.accepted_steps
    torch.testing.assert_close(_final(own), _final(synchronous), rtol=1e-10, atol=1e-12)
    for key, value in synchronous.samples.items():
        torch.testing.assert_close(own.samples[key], value, rtol=1e-8, atol=1e-10, equal_nan=True, msg=key)


class _Progress:
    """A progress bar that notes, at each update, whether a window of runs settling their own ends is under way, and
    interrupts the run once it has simulated ``stop_at`` seconds."""

    def __init__(self, stop_at=math.inf):
        self.n, self.stop_at, self.inside, self.updates = 0.0, stop_at, False, []

    def update(self, seconds):
        self.n += seconds
        self.updates.append((self.n, self.inside))
        if self.n >= self.stop_at - 1e-9:
            raise KeyboardInterrupt


def test_a_window_samples_each_segment_once_every_run_has_settled_it_and_an_interruption_keeps_them(monkeypatch):
    """Inside a window whose runs settle their own ends, a segment is sampled (its samples out, the progress moved
    on) as soon as the slowest run has settled it, not at the window's end; so a Ctrl-C there keeps every segment
    sampled, and the run ends at the last of them with the uninterrupted run's samples and state up to there."""
    from aac_torch import simulation

    overrides = ("t_final=8", "batch.size=40", "seed=2")
    progress = _Progress()
    integrate = simulation._Simulation.integrate_settling

    def noted(self, *args):
        progress.inside = True
        try:
            return integrate(self, *args)
        finally:
            progress.inside = False

    monkeypatch.setattr(simulation._Simulation, "integrate_settling", noted)
    whole = _simulate(_experiment(*overrides), progress=progress)
    inside = [t for t, within in progress.updates if within]
    assert len(inside) > 40 and inside[-1] == pytest.approx(8.0)  # one window from the full stacks to the end
    assert whole.divergence  # runs froze inside it

    stopped = _simulate(_experiment(*overrides), progress=_Progress(stop_at=6.0))
    assert stopped.status == "interrupted" and stopped.t_final == pytest.approx(6.0)
    kept = whole.samples["t"] <= 6.0 + 1e-9
    assert len(stopped.samples["t"]) == int(kept.sum()) and stopped.samples["t"][-1] == pytest.approx(6.0)
    for key in ("x", "Wc", "theta_hat", "J", "lambda_min"):
        torch.testing.assert_close(stopped.samples[key], whole.samples[key][:, kept], rtol=0, atol=0, msg=key)
    torch.testing.assert_close(stopped.final_state.x, whole.samples["x"][:, kept][:, -1], rtol=0, atol=0)
    assert [e for e in stopped.divergence] == [e for e in whole.divergence if e["time"] <= 6.0]


class _KickAfter(aac.PaperProbe):
    """The paper's probe, plus ``kick`` on every input from ``t_kick`` on: a run that goes wrong mid-run."""

    def __init__(self, t_kick: float, kick: float):
        super().__init__()
        self.t_kick, self.kick = t_kick, kick

    def forward(self, t, batch_size, m):
        kicked = torch.where(t >= self.t_kick, self.kick, 0.0)
        return super().forward(t, batch_size, m) + (kicked if t.ndim == 0 else kicked[:, None])


def _alone_with_windows_noted(monkeypatch, probe=None, *overrides):
    """A run alone (t_final 12), with the most segments a window held and the windows taken again one at a time."""
    from aac_torch import simulation

    noted = {"segments": 0, "resyncs": 0, "windows": []}
    window_of = simulation._Window.of

    def of(segments):
        noted["segments"] = max(noted["segments"], len(segments))
        noted["windows"].append((segments[0].a, segments[-1].b, len(segments)))
        return window_of(segments)

    class Resync(simulation._Resync):
        def __init__(self, *args):
            noted["resyncs"] += 1
            super().__init__(*args)

    monkeypatch.setattr(simulation._Window, "of", staticmethod(of))
    monkeypatch.setattr(simulation, "_Resync", Resync)
    experiment = _experiment("t_final=12", *overrides)
    if probe is not None:
        experiment.system.probe = probe
    return _simulate(experiment), noted


def _same_run(windowed, one_at_a_time, atol=0.0):
    assert (windowed.status, windowed.message, windowed.t_final) == (one_at_a_time.status, one_at_a_time.message,
                                                                     one_at_a_time.t_final)
    assert windowed.accepted_steps == one_at_a_time.accepted_steps
    assert windowed.samples.keys() == one_at_a_time.samples.keys()
    for key, value in windowed.samples.items():
        torch.testing.assert_close(value, one_at_a_time.samples[key], rtol=0, atol=atol, msg=key)
    torch.testing.assert_close(_final(windowed), _final(one_at_a_time), rtol=0, atol=atol)
    assert torch.equal(windowed.stack.times, one_at_a_time.stack.times)


@pytest.mark.parametrize("overrides, atol", [((), 0.0), (("experiment=ibvs_paper",), 1e-12)], ids=["wmr", "ibvs"])
def test_a_run_alone_through_windows_of_segments_is_the_run_one_segment_at_a_time(monkeypatch, overrides, atol):
    """Once its stack settles, a run alone integrates several segments at once and settles their ends in one
    evaluation (_EndsAhead); where its stack takes a point, the rest of the window is left to the next windows.
    The same steps, stacks, samples and state as one segment at a time (the WMR run exactly; the IBVS run to
    rounding: its candidates' probe at a vector of times)."""
    from aac_torch import simulation

    windowed, noted = _alone_with_windows_noted(monkeypatch, None, *overrides)
    assert noted["segments"] >= 16 and noted["resyncs"] == 0
    monkeypatch.setattr(simulation, "_WINDOW_SEGMENTS", 1)
    one_at_a_time, noted = _alone_with_windows_noted(monkeypatch, None, *overrides)
    assert noted["segments"] == 1
    assert windowed.status == "ok" and windowed.nfe >= one_at_a_time.nfe
    _same_run(windowed, one_at_a_time, atol)


@pytest.mark.parametrize("kick, resyncs, reason, atol", [(math.nan, 1, "the solver stalled after t = 8.", 0.0),
                                                        (10.0, 0, "run 0 at t = 9.05 s: |x| > 3.5", 1e-10)],
                         ids=["stall", "divergence"])
def test_a_run_alone_that_goes_wrong_inside_a_window_ends_where_one_segment_at_a_time_ends(monkeypatch, kick,
                                                                                          resyncs, reason, atol):
    """A stall inside a run alone's window takes the window again one segment at a time, and a divergence found
    by the window's one evaluation of its segment ends freezes the run in its segment: either way the run ends
    where it ends one segment at a time, with the same steps, message and samples (the stall's exactly; the
    divergence's to rounding: after the kick the candidates' probe at a vector of times moves the stack's points
    by about 1e-13)."""
    from aac_torch import simulation

    windowed, noted = _alone_with_windows_noted(monkeypatch, _KickAfter(8.83, kick), "limits.state=3.5")
    assert noted["segments"] >= 16 and noted["resyncs"] == resyncs
    assert windowed.status == "diverged" and windowed.message.startswith(reason), windowed.message
    if not resyncs:  # the divergence was found in a window of several segments
        assert any(a < 9.05 <= b and count > 1 for a, b, count in noted["windows"]), noted["windows"]
    monkeypatch.setattr(simulation, "_WINDOW_SEGMENTS", 1)
    one_at_a_time, _ = _alone_with_windows_noted(monkeypatch, _KickAfter(8.83, kick), "limits.state=3.5")
    _same_run(windowed, one_at_a_time, atol)
