"""The project's adaptive Runge-Kutta stepper, tested as torchdiffeq tests its solvers: problems with exact solutions
for every method and dtype, and torchdiffeq's own odeint for the same steps and evaluations; then what is its own:
every run of a batch steps as it would alone, a frozen run costs nothing, a stall is a typed exception."""

import math

import pytest
import torch
from torchdiffeq import odeint

from aac_torch.stepper import ADAPTIVE_METHODS, AdaptiveStepper, SolverStalled, interpolant, tableau


def decay_and_forcing(rates):
    """y1' = -k y1 + sin t, y2' = -y2 / 2, with k = rates[run]: each run's own problem, exact below."""

    def func(t, y, runs):
        k = rates[runs]
        return torch.stack([-k * y[:, 0] + torch.sin(t), -0.5 * y[:, 1]], dim=1)

    return func


def exact(rates, t, y0):
    k = rates[:, None]
    particular = lambda s: (k * torch.sin(s) - torch.cos(s)) / (k * k + 1)  # noqa: E731
    first = particular(t) + (y0[:, :1] - particular(torch.zeros_like(t))) * torch.exp(-k * t)
    return torch.stack([first, y0[:, 1:] * torch.exp(-0.5 * t)], dim=-1)  # (B, T, 2)


# rtol (per method: a second-order method at 1e-9 takes a hundred thousand steps) and the error allowed at the
# requested times: they fall between steps, where the dense output is torchdiffeq's quartic for every method,
# fourth-order accurate whatever the method's own order (dopri8's long steps)
RTOL = {torch.float64: {"dopri5": 1e-9, "dopri8": 1e-10, "bosh3": 1e-8, "fehlberg2": 1e-7, "adaptive_heun": 1e-7},
        torch.float32: dict.fromkeys(ADAPTIVE_METHODS, 1e-5)}
ALLOWED = {torch.float64: 1e-5, torch.float32: 2e-3}


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
@pytest.mark.parametrize("method", ADAPTIVE_METHODS)
def test_every_method_and_dtype_meets_the_exact_solution(method, dtype):
    rtol, allowed = RTOL[dtype][method], ALLOWED[dtype]
    atol = rtol / 100
    rates = torch.tensor([0.5, 3.0, 20.0], dtype=dtype)
    y0 = torch.tensor([[1.0, 2.0], [-1.0, 0.5], [0.3, 1.0]], dtype=dtype)
    stepper = AdaptiveStepper(decay_and_forcing(rates), 0.0, y0, [1, 1], method, rtol, atol)
    times = [0.25, 0.5, 1.0, 1.7, 3.0]
    got = stepper.advance(times).transpose(0, 1)  # (B, T, 2)
    want = exact(rates.double(), torch.tensor(times, dtype=torch.float64), y0.double()).to(dtype)
    assert got.dtype == dtype
    torch.testing.assert_close(got, want, rtol=0, atol=allowed)
    assert (stepper.accepted[2] > stepper.accepted[0]).item()  # the stiffer run took more steps, and its own


@pytest.mark.parametrize("method", ADAPTIVE_METHODS)
def test_a_single_run_takes_torchdiffeqs_steps(method):
    """Same initial step, error norm, step-size rule and dense output: odeint's values to rounding, and as many
    evaluations."""
    rates = torch.tensor([4.0], dtype=torch.float64)
    y0 = torch.tensor([[1.0, 2.0]], dtype=torch.float64)
    row_func = decay_and_forcing(rates)
    calls = {"ours": 0, "odeint": 0}

    def ours(t, y, runs):
        calls["ours"] += 1
        return row_func(t, y, runs)

    def theirs(t, y):
        calls["odeint"] += 1
        return row_func(t.reshape(1), y[None], torch.zeros(1, dtype=torch.long))[0]

    times = [0.3, 0.9, 2.0, 4.5]
    stepper = AdaptiveStepper(ours, 0.0, y0, [2], method, 1e-7, 1e-9)  # one part: odeint's norm of one tensor
    got = stepper.advance(times)[:, 0]
    want = odeint(theirs, y0[0], torch.tensor([0.0, *times], dtype=torch.float64), method=method, rtol=1e-7,
                  atol=1e-9)[1:]
    # dopri8's midpoint weights are large (tens), so the two ways of combining the stages round differently
    tolerance = 1e-9 if method == "dopri8" else 1e-12
    torch.testing.assert_close(got, want, rtol=tolerance, atol=1e-14)
    assert calls["ours"] == calls["odeint"]


def test_each_run_of_a_batch_steps_as_it_would_alone():
    rates = torch.tensor([0.5, 40.0, 3.0, 400.0], dtype=torch.float64)
    y0 = torch.tensor([[1.0, 2.0], [-1.0, 0.5], [0.3, 1.0], [2.0, -1.0]], dtype=torch.float64)
    times = [0.1, 0.2, 0.7, 1.5]
    batch = AdaptiveStepper(decay_and_forcing(rates), 0.0, y0, [1, 1])
    together = batch.advance(times)
    for run in range(4):
        alone = AdaptiveStepper(decay_and_forcing(rates[run:run + 1]), 0.0, y0[run:run + 1], [1, 1])
        torch.testing.assert_close(together[:, run], alone.advance(times)[:, 0], rtol=1e-13, atol=1e-15)
        assert batch.accepted[run] == alone.accepted[0] and batch.rejected[run] == alone.rejected[0]


def test_a_stiff_run_costs_only_its_own_evaluations():
    rates = torch.tensor([0.5, 0.5, 0.5, 2000.0], dtype=torch.float64)
    rows = []

    def func(t, y, runs):
        rows.append(len(runs))
        return decay_and_forcing(rates)(t, y, runs)

    stepper = AdaptiveStepper(func, 0.0, torch.ones(4, 2, dtype=torch.float64), [1, 1])
    stepper.advance([1.0])
    calm, stiff = int(stepper.accepted[0]), int(stepper.accepted[3])
    assert stiff > 20 * calm
    evaluated_rows = sum(rows)
    # every run's evaluations: 2 to start, 6 per attempt (dopri5); the stiff one's do not multiply the calm ones'
    attempts = stepper.accepted + stepper.rejected
    assert evaluated_rows == 2 * 4 + 6 * int(attempts.sum())


def test_a_frozen_run_is_never_evaluated_and_holds_its_state():
    rates = torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)
    seen = set()

    def func(t, y, runs):
        seen.update(runs.tolist())
        return decay_and_forcing(rates)(t, y, runs)

    y0 = torch.tensor([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]], dtype=torch.float64)
    stepper = AdaptiveStepper(func, 0.0, y0, [1, 1])
    seen.clear()
    out = stepper.advance([0.5, 1.0], active=torch.tensor([True, False, True]))
    assert seen == {0, 2}
    assert torch.equal(out[:, 1], y0[1].expand(2, 2))


def test_too_many_steps_and_an_underflowing_step_are_stalls_on_their_runs():
    rates = torch.tensor([0.5, 1e6], dtype=torch.float64)
    stepper = AdaptiveStepper(decay_and_forcing(rates), 0.0, torch.ones(2, 2, dtype=torch.float64), [1, 1],
                              max_num_steps=50)
    with pytest.raises(SolverStalled, match="max_num_steps exceeded") as stall:
        stepper.advance([1.0])
    assert stall.value.runs == [1]

    def blows_up(t, y, runs):
        return y * y * 1e3

    stepper = AdaptiveStepper(blows_up, 0.0, torch.ones(1, 2, dtype=torch.float64), [2])
    with pytest.raises(SolverStalled) as stall:
        stepper.advance([1.0])
    assert stall.value.runs == [0]


def test_a_step_below_the_times_resolution_or_nan_is_a_stall_and_not_an_endless_loop():
    """Rates of 1e300 (a gain of 1e300 in a law) overflow the error ratio: without the floor the step turned NaN
    and was rejected until max_num_steps (2^31 by default), which never came in practice."""
    def huge(t, y, runs):
        return torch.full_like(y, 1e300) * (1 + y.abs())

    stepper = AdaptiveStepper(huge, 0.0, torch.ones(2, 2, dtype=torch.float64), [1, 1])
    with pytest.raises(SolverStalled, match="non-finite step|underflow") as stall:
        stepper.advance([0.1])
    assert sorted(stall.value.runs) == [0, 1]
    assert stepper.accepted.max() < 10 and stepper.rejected.max() < 2000
    alone = AdaptiveStepper(huge, 0.0, torch.ones(1, 2, dtype=torch.float64), [1, 1])  # its step rule in floats
    with pytest.raises(SolverStalled, match="non-finite step|underflow") as stall:
        alone.advance([0.1])
    assert stall.value.runs == [0] and alone.accepted.max() < 10 and alone.rejected.max() < 2000

    def stiff(t, y, runs):  # stable only for steps below about 3e-30 s: far below a 0.1 s span's 2.2e-17 s
        return -1e30 * y

    stepper = AdaptiveStepper(stiff, 0.0, torch.ones(1, 2, dtype=torch.float64), [2])
    with pytest.raises(SolverStalled, match="underflow in dt"):
        stepper.advance([0.1])
    assert stepper.accepted.max() < 10 and stepper.rejected.max() < 1000


def test_a_restart_goes_on_from_the_given_state_with_the_step_it_had():
    rates = torch.tensor([1.0, 1.0], dtype=torch.float64)
    stepper = AdaptiveStepper(decay_and_forcing(rates), 0.0, torch.ones(2, 2, dtype=torch.float64), [1, 1])
    first = stepper.advance([0.5])[0]
    dt = stepper.dt.clone()
    stepper.restart(0.5, 2 * first[1:], torch.tensor([1]))
    assert torch.equal(stepper.dt, dt) and stepper.t1[1] == 0.5
    second = stepper.advance([1.0])[0]
    # run 1 doubled at 0.5: the problem is linear in y but for the forcing, so compare with the exact solution
    want = exact(rates[1:].double(), torch.tensor([0.5]), 2 * first[1:])[0, 0]
    particular = lambda s: (torch.sin(s) - torch.cos(s)) / 2  # noqa: E731
    t = torch.tensor(0.5, dtype=torch.float64)
    expected = particular(t + 0.5) + (2 * first[1, 0] - particular(t)) * math.exp(-0.5)
    torch.testing.assert_close(second[1, 0], expected, rtol=0, atol=1e-6)
    assert want.shape == (2,)


@pytest.mark.parametrize("method", ADAPTIVE_METHODS)
def test_the_dense_output_operator_is_torchdiffeqs_interpolant(method):
    from torchdiffeq._impl.interp import _interp_evaluate, _interp_fit

    data = tableau(method)
    generator = torch.Generator().manual_seed(3)
    y0 = torch.randn(5, generator=generator, dtype=torch.float64)
    k = torch.randn(data.stages, 5, generator=generator, dtype=torch.float64)
    h = 0.3
    c_sol, c_mid = torch.tensor(data.c_sol, dtype=torch.float64), torch.tensor(data.c_mid, dtype=torch.float64)
    coefficients = _interp_fit(y0, y0 + h * c_sol @ k, y0 + h * c_mid @ k, k[0], k[-1], torch.tensor(h))
    operator = interpolant(data, torch.float64, torch.device("cpu"))
    for x in (0.0, 0.25, 0.6, 1.0):
        weights = torch.tensor([x ** p for p in range(5)], dtype=torch.float64) @ operator
        ours = weights[0] * y0 + h * weights[1:] @ k
        theirs = _interp_evaluate(coefficients, torch.tensor(0.0), torch.tensor(h), torch.tensor(x * h))
        torch.testing.assert_close(ours, theirs, rtol=1e-13, atol=1e-13)


def test_several_segments_in_one_call_take_the_steps_of_one_call_per_segment():
    """advance_through: the same steps and values as one advance per segment, some columns at every time and the
    whole state at the ends, and max_num_steps counted per segment."""
    rates = torch.tensor([0.5, 3.0, 40.0], dtype=torch.float64)
    y0 = torch.tensor([[1.0, 2.0], [0.5, -1.0], [2.0, 1.0]], dtype=torch.float64)
    segments = [[0.05, 0.1], [0.15, 0.2], [0.3]]
    one_by_one = AdaptiveStepper(decay_and_forcing(rates), 0.0, y0, [1, 1])
    expected = torch.cat([one_by_one.advance(times) for times in segments])
    through = AdaptiveStepper(decay_and_forcing(rates), 0.0, y0, [1, 1])
    times = [t for segment in segments for t in segment]
    light, ends, _ = through.advance_through(times, columns=torch.tensor([1]), ends=[1, 3, 4])
    torch.testing.assert_close(light, expected[..., 1:], rtol=1e-13, atol=1e-15)
    torch.testing.assert_close(ends, expected[[1, 3, 4]], rtol=1e-13, atol=1e-15)
    assert torch.equal(through.accepted, one_by_one.accepted)
    budget = int((one_by_one.accepted + one_by_one.rejected).max())  # the stiff run's attempts in all three
    per_segment = AdaptiveStepper(decay_and_forcing(rates), 0.0, y0, [1, 1], max_num_steps=budget // 2)
    per_segment.advance_through(times, ends=[1, 3, 4])  # no segment needs that many
    with pytest.raises(SolverStalled):
        AdaptiveStepper(decay_and_forcing(rates), 0.0, y0, [1, 1], max_num_steps=budget // 2).advance(times)


def test_a_restart_inside_a_call_rewinds_to_the_steps_at_that_end():
    """A run restarted at a segment's end after stepping beyond it goes on exactly as if it had stopped there."""
    rates = torch.tensor([2.0, 7.0], dtype=torch.float64)
    y0 = torch.ones(2, 2, dtype=torch.float64)
    stopped = AdaptiveStepper(decay_and_forcing(rates), 0.0, y0, [1, 1])
    at_end = stopped.advance([0.1, 0.2])[-1]
    stopped.restart(0.2, 1.5 * at_end)
    expected = stopped.advance([0.3, 0.4])
    ahead = AdaptiveStepper(decay_and_forcing(rates), 0.0, y0, [1, 1])
    _, at_ends, steps = ahead.advance_through([0.1, 0.2, 0.3, 0.4], ends=[1, 3])
    ahead.rewind(torch.arange(2), steps[0])
    ahead.restart(0.2, 1.5 * at_ends[0])
    torch.testing.assert_close(ahead.advance([0.3, 0.4]), expected, rtol=1e-13, atol=1e-15)
    assert torch.equal(ahead.accepted, stopped.accepted) and torch.equal(ahead.rejected, stopped.rejected)


def test_a_snapshot_taken_back_repeats_the_same_steps():
    rates = torch.tensor([1.0, 30.0], dtype=torch.float64)
    stepper = AdaptiveStepper(decay_and_forcing(rates), 0.0, torch.ones(2, 2, dtype=torch.float64), [1, 1])
    stepper.advance([0.2])
    snapshot = stepper.snapshot()
    first = stepper.advance([0.5, 1.0])
    stepper.restore(snapshot)
    assert torch.equal(stepper.advance([0.5, 1.0]), first)
    with pytest.raises(ValueError, match="snapshot: y1 of shape"):
        stepper.restore({**snapshot, "y1": torch.ones(3, 2, dtype=torch.float64)})


def test_runs_settled_at_their_own_ends_inside_a_call_step_as_if_stopped_there():
    """advance_through(at_end=): a run whose right-hand side changes at an end (its rate doubled) restarts there and
    goes on exactly as one call per segment with a restart between, a frozen run holds its state at its segment's
    start in every later output, and the others are not touched: the same outputs and step counts."""
    base = torch.tensor([0.5, 3.0, 40.0, 2.0], dtype=torch.float64)
    y0 = torch.tensor([[1.0, 2.0], [0.5, -1.0], [2.0, 1.0], [1.0, 1.0]], dtype=torch.float64)
    segments = [[0.05, 0.1], [0.15, 0.2], [0.25, 0.3], [0.4]]
    ends = [1, 3, 5, 6]
    changes, freeze_at = {(1, 0), (1, 2), (2, 1)}, (3, 1)  # (run, end): rate doubled there; run 3 frozen in segment 1

    rates = base.clone()
    one_by_one = AdaptiveStepper(decay_and_forcing(rates), 0.0, y0, [1, 1])
    active = torch.ones(4, dtype=torch.bool)
    expected, start = [], y0.clone()
    for j, times in enumerate(segments):
        out = one_by_one.advance(times, active)
        if freeze_at[1] == j:  # frozen at the segment's start: its outputs there are that state
            out[:, freeze_at[0]] = start[freeze_at[0]]
            active[freeze_at[0]] = False
            one_by_one.y1[freeze_at[0]] = start[freeze_at[0]]
        expected.append(out)
        start = out[-1].clone()
        for run, end in changes:
            if end == j:
                rates[run] *= 2
                one_by_one.restart(times[-1], out[-1][run:run + 1], torch.tensor([run]))
    expected = torch.cat(expected)

    rates = base.clone()
    settled = []

    def at_end(runs, j, out, kept):
        settled.append(list(zip(runs.tolist(), j.tolist())))
        restart = torch.tensor([(r, e) in changes for r, e in zip(runs.tolist(), j.tolist())])
        freeze = torch.tensor([(r, e) == freeze_at for r, e in zip(runs.tolist(), j.tolist())])
        rates[runs[restart]] *= 2
        return restart, freeze

    through = AdaptiveStepper(decay_and_forcing(rates), 0.0, y0, [1, 1])
    light, at_ends, _ = through.advance_through([t for s in segments for t in s], ends=ends, at_end=at_end,
                                                start=y0)
    torch.testing.assert_close(light, expected, rtol=1e-13, atol=1e-15)
    torch.testing.assert_close(at_ends, expected[ends], rtol=1e-13, atol=1e-15)
    assert torch.equal(through.accepted, one_by_one.accepted) and torch.equal(through.rejected, one_by_one.rejected)
    reached = [pair for call in settled for pair in call]
    assert sorted(reached) == sorted({(r, e) for r in range(3) for e in range(4)} | {(3, 0), (3, 1)})
    assert any(len({e for _, e in call}) > 1 for call in settled)  # runs at different ends settled in one call
    with pytest.raises(ValueError, match="start"):
        through.advance_through([0.5], ends=[0], at_end=at_end)
