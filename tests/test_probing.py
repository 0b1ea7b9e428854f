"""Probing signals: the sines formula against an independent evaluation, decay, switch-off, config, and the probe
as sampled and logged."""

import importlib
import math

import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from aac_torch import compose
from aac_torch.errors import ConfigError
from aac_torch.experiment import build
from aac_torch.outputs.tensorboard import TensorBoardLogger
from aac_torch.probing import NoProbe, PaperProbe, SinesProbe, probed
from aac_torch.simulation import simulate

AMPLITUDES = [[0.5, 0.2], [0.3, 0.0]]
FREQUENCIES = [[1.1, 2.9], [1.7, 3.7]]
PHASES = [[0.0, 0.4], [-1.0, 2.0]]


def expected(t, decay=0.0, t_off=None, amplitudes=AMPLITUDES, frequencies=FREQUENCIES, phases=PHASES):
    """The formula, channel by channel, in plain floats."""
    if t_off is not None and t >= t_off:
        return [0.0] * len(amplitudes)
    return [math.exp(-decay * t) * sum(a * math.sin(w * t + p) for a, w, p in zip(ar, wr, pr))
            for ar, wr, pr in zip(amplitudes, frequencies, phases)]


@pytest.mark.parametrize("t", [0.0, 0.37, 1.0, 12.25, 39.99])
def test_sines_per_channel_match_the_formula(t):
    probe = SinesProbe(AMPLITUDES, FREQUENCIES, PHASES)
    value = probe(torch.tensor(t), 3, 2)
    assert value.shape == (3, 2)
    torch.testing.assert_close(value, torch.tensor(expected(t)).expand(3, 2), rtol=0, atol=1e-15)


def test_per_run_tables_give_each_row_its_run_s_formula():
    # two runs of a batch, each with its own tables, decay and t_off; rows run-major at their own times
    runs = [dict(decay=0.3, t_off=5.0), dict(amplitudes=[[0.1, 0.6], [0.2, 0.2]], frequencies=[[2.0, 0.5], [1.0, 4.0]],
                                            phases=[[1.0, 0.0], [0.0, -0.5]], decay=0.0, t_off=2.0)]
    probes = [SinesProbe(**{"amplitudes": AMPLITUDES, "frequencies": FREQUENCIES, "phases": PHASES, **run})
              for run in runs]
    batch = probes[0]
    for name in ("amplitudes", "frequencies", "phases"):
        batch.set_per_run(name, torch.stack([getattr(probe, name) for probe in probes]))
    for name in ("decay", "t_off"):
        batch.set_per_run(name, torch.tensor([getattr(probe, name) for probe in probes]))
    times = [0.4, 3.0, 6.0]  # the second run is off at 3.0 s, the first at 6.0 s
    rows = torch.tensor(times * 2)
    value = batch(rows, 6, 2)
    for index, t in enumerate(rows.tolist()):
        run = {**dict(amplitudes=AMPLITUDES, frequencies=FREQUENCIES, phases=PHASES), **runs[index // 3]}
        torch.testing.assert_close(value[index], torch.tensor(expected(t, **run)), rtol=0, atol=1e-15)
    with batch.for_runs(torch.tensor([1])):  # a per-run solver's subset: run 1 alone, at a 0-d time
        torch.testing.assert_close(batch(torch.tensor(0.4), 1, 2)[0],
                                   torch.tensor(expected(0.4, **runs[1])),
                                   rtol=0, atol=1e-15)


def test_flat_lists_and_numbers_broadcast_to_every_channel():
    probe = SinesProbe(amplitudes=0.4, frequencies=[1.0, 2.0], phases=0.1)
    t = 0.8
    same = 0.4 * math.sin(1.0 * t + 0.1) + 0.4 * math.sin(2.0 * t + 0.1)
    torch.testing.assert_close(probe(torch.tensor(t), 2, 3), torch.full((2, 3), same), rtol=0, atol=1e-15)


def test_decay_scales_by_the_exponential():
    probe = SinesProbe(AMPLITUDES, FREQUENCIES, PHASES, decay=0.3)
    for t in [0.5, 2.0, 7.5]:
        torch.testing.assert_close(probe(torch.tensor(t), 1, 2)[0], torch.tensor(expected(t, decay=0.3)),
                                   rtol=0, atol=1e-15)
    # the envelope: with one sine at phase pi/2, p(t) = e^(-0.3 t) cos(0) at t = 0 and e^(-0.3 2 pi) at t = 2 pi
    envelope = SinesProbe(1.0, 1.0, math.pi / 2, decay=0.3)
    assert envelope(torch.tensor(2 * math.pi), 1, 1).item() == pytest.approx(math.exp(-0.6 * math.pi), rel=1e-12)


def test_switch_off_at_t_off():
    probe = SinesProbe(AMPLITUDES, FREQUENCIES, PHASES, t_off=40.0)
    before = probe(torch.tensor(40.0 - 1e-9), 1, 2)[0]
    torch.testing.assert_close(before, torch.tensor(expected(40.0 - 1e-9)), rtol=0, atol=1e-15)
    assert before.abs().max() > 0.1
    for t in [40.0, 40.5, 100.0]:
        assert torch.equal(probe(torch.tensor(t), 2, 2), torch.zeros(2, 2))


def paper_formula(t, amplitude=0.01, decay=1.0):
    """The paper's probe in plain floats, written out once more."""
    return amplitude * math.exp(-decay * t) * (
        math.sin(math.pi * t / 5) ** 2 * math.cos(math.pi * t / 2) + math.sin(2 * math.pi * t / 3) ** 2 * math.cos(0.1 * t)
        + math.sin(-1.2 * math.exp(-0.01 * t)) ** 2 * math.cos(0.5 * t) + math.sin(math.exp(-0.1 * t)) ** 5)


@pytest.mark.parametrize("t", [0.0, 0.37, 1.0, 12.25, 39.99])
def test_paper_probe_in_floats_matches_its_tensor_formula(t):
    """The solver's 0-d time takes the Python-float route; it agrees with the tensor formula to rounding."""
    probe = PaperProbe(amplitude=0.3, decay=0.2)
    value = probe(torch.tensor(t), 3, 2)
    assert value.shape == (3, 2) and value.dtype == torch.float64
    torch.testing.assert_close(value, probe.signal(torch.tensor(t)).expand(3, 2), rtol=1e-13, atol=1e-17)
    assert value[0, 0].item() == pytest.approx(paper_formula(t, 0.3, 0.2), rel=1e-13, abs=1e-17)


PROBES = {
    "none": lambda: NoProbe(),
    "paper": lambda: PaperProbe(),
    "sines_per_channel": lambda: SinesProbe(AMPLITUDES, FREQUENCIES, PHASES, decay=0.1, t_off=1.0),
    "sines_shared": lambda: SinesProbe(0.4, [1.0, 2.0], 0.1),
}


@pytest.mark.parametrize("name", list(PROBES))
def test_one_time_per_row_equals_the_calls_at_each_time(name):
    """forward(t (R,), R, m): row i is the probe at t[i], as a call at that 0-d time gives it (the sampling stacks
    several instants of a batch as rows)."""
    probe = PROBES[name]()
    times = torch.tensor([0.0, 0.37, 0.37, 0.999, 1.0, 2.5, 12.25])
    rows = probe(times, len(times), 2)
    assert rows.shape == (len(times), 2)
    each = torch.cat([probe(t, 1, 2) for t in times])
    torch.testing.assert_close(rows, each, rtol=1e-13, atol=1e-17)


@pytest.mark.parametrize("kwargs, key", [
    ({"amplitudes": [0.1, 0.2], "frequencies": [1.0, 2.0, 3.0]}, "frequencies"),  # the one that does not match
    ({"phases": [0.0, 1.0]}, "phases"),  # against the default three frequencies: it named amplitudes
    ({"frequencies": []}, "frequencies"),  # no sine: no probing, without a word
    ({"amplitudes": [[[0.1]]]}, "amplitudes"),
    ({"frequencies": "fast"}, "frequencies"),
    ({"phases": [0.0, float("nan")]}, "phases"),
    ({"decay": -1.0}, "decay"),
    ({"t_off": 0.0}, "t_off"),
])
def test_bad_sines_name_the_key(kwargs, key):
    with pytest.raises(ConfigError, match=f"^{key}: expected"):
        SinesProbe(**kwargs)


def test_rows_must_match_the_inputs():
    probe = SinesProbe([[0.1], [0.2], [0.3]], 1.0)
    with pytest.raises(ConfigError, match="^amplitudes: expected one row .* 2"):
        probe(torch.tensor(0.0), 1, 2)


def composed(*overrides):
    return compose(*overrides)


def test_sines_group_builds_from_config():
    probe = build(composed("probing=sines", "probing.t_off=2.0", "probing.decay=0.1")).system.probe
    assert isinstance(probe, SinesProbe) and probe.t_off == 2.0 and probe.decay == 0.1
    assert isinstance(build(composed("probing=none")).system.probe, NoProbe)


def test_probe_is_sampled_as_applied_and_logged(tmp_path):
    experiment = build(composed("experiment=linear_optimal", "probing.t_off=0.2"))
    logger = TensorBoardLogger(tmp_path / "tb")
    result = simulate(experiment.system, experiment.x0, 0.3, 0.01, experiment.solver, callbacks=[logger])
    logger.close()
    samples = result.samples
    assert samples["probe"].shape == (1, 31, 2)
    torch.testing.assert_close(samples["probe"], samples["u"] - samples["u_hat"], rtol=0, atol=0)
    cfg = experiment.system.probe
    formula = torch.tensor([expected(t, t_off=0.2, amplitudes=cfg.amplitudes.tolist(),
                                     frequencies=cfg.frequencies.tolist(), phases=cfg.phases.tolist())
                            for t in samples["t"].tolist()])
    torch.testing.assert_close(samples["probe"][0], formula, rtol=0, atol=1e-14)
    assert samples["probe"][0, samples["t"] >= 0.2].abs().max() == 0
    events = EventAccumulator(str(tmp_path / "tb"), size_guidance={"scalars": 0}).Reload()
    assert {"control/probe/0", "control/probe/1"} <= set(events.Tags()["scalars"])
    logged = [event.value for event in events.Scalars("control/probe/1")]
    assert logged == pytest.approx(formula[:, 1].tolist(), abs=1e-6)  # TensorBoard stores float32


def test_the_paper_probe_in_python_floats_is_its_tensor_formula():
    probe = PaperProbe(amplitude=0.3, decay=0.2)
    times = torch.linspace(0.0, 30.0, 301, dtype=torch.float64)
    floats = torch.tensor([probe.value(float(t)) for t in times], dtype=torch.float64)
    torch.testing.assert_close(floats, probe.signal(times), rtol=1e-13, atol=1e-16)
    assert torch.equal(probe(times[7], 3, 2), torch.full((3, 2), probe.value(float(times[7])), dtype=torch.float64))


class _Doubled(PaperProbe):
    """A subclass with a forward of its own: the closed loop must apply what it returns."""

    def forward(self, t, batch_size, m):
        return 2.0 * super().forward(t, batch_size, m)


@pytest.mark.parametrize("name", [*PROBES, "subclass", "hooked", "module"])
@pytest.mark.parametrize("t", [torch.tensor(0.37, dtype=torch.float64),
                               torch.tensor([0.0, 0.37, 2.5], dtype=torch.float64)], ids=["one_time", "per_row"])
def test_the_control_applied_is_u_hat_plus_the_probe_s_forward(name, t):
    """probed(u_hat, probe, t) is u_hat + forward(t, B, m) exactly, whatever route it takes: the paper probe's one
    Python number at a 0-d time, a subclass's own forward, forward hooks, a plain module with a probe's forward."""
    if name == "subclass":
        probe = _Doubled(amplitude=0.3)
    elif name == "hooked":
        probe = PaperProbe(amplitude=0.3)
        probe.register_forward_hook(lambda module, args, output: output + 1.0)
    elif name == "module":
        probe = torch.nn.Module()
        probe.forward = lambda t, batch_size, m: torch.full((batch_size, m), 0.25, dtype=torch.float64)
    else:
        probe = PROBES[name]()
    u_hat = torch.tensor([[0.1, -0.2], [0.3, 0.4], [-0.5, 0.6]], dtype=torch.float64)
    applied = probed(u_hat, probe, t)
    assert applied.shape == u_hat.shape
    assert torch.equal(applied, u_hat + probe(t, 3, 2))
    if name in ("subclass", "hooked"):  # their forward changed the signal, and that is what was added
        assert not torch.equal(applied, u_hat + PaperProbe(amplitude=0.3)(t, 3, 2))


# probes of a user's module, importable as a user's own would be: one that reads t as one number and one that
# broadcasts a (rows,) t against its (rows, m) result
USER_PROBES = '''
import importlib
import math
import torch
from aac_torch.probing import Probe


class ScalarTime(Probe):
    def forward(self, t, batch_size, m):
        return torch.full((batch_size, m), 0.2 * math.sin(3.0 * float(t)))


class BroadcastTime(Probe):
    def forward(self, t, batch_size, m):
        return 0.2 * torch.sin(3.0 * t) * torch.ones(batch_size, m, dtype=t.dtype)
'''


@pytest.fixture
def user_probes(tmp_path, monkeypatch):
    (tmp_path / "userprobes.py").write_text(USER_PROBES)
    monkeypatch.syspath_prepend(str(tmp_path))
    return importlib.import_module("userprobes")


@pytest.mark.parametrize("name, got", [("ScalarTime", "ValueError"), ("BroadcastTime", "RuntimeError")])
def test_a_probe_for_one_kind_of_t_only_is_refused_before_the_run(user_probes, name, got):
    """The sampling calls the probe with one time per row: a probe that takes only a 0-d t (the solver's) is refused
    when the experiment is built, and by simulate, on its key, not at the first sample."""
    with pytest.raises(ConfigError) as error:
        build(composed("probing=none", f"probing._target_=userprobes.{name}"))
    assert error.value.key == "probing" and "one time per row (batch_size,)" in str(error.value), str(error.value)
    assert f"at t of shape (4,): {got}" in str(error.value) and "\n" not in str(error.value), str(error.value)
    system = build(composed("probing=none")).system
    system.probe = getattr(user_probes, name)()
    with pytest.raises(ConfigError) as error:
        simulate(system, torch.zeros(3, system.plant.n), 0.1, 0.01)
    assert error.value.key == "probe" and f"at t of shape (3,): {got}" in str(error.value), str(error.value)
