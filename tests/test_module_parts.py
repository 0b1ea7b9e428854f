"""aac_torch.module_parts.Part: a submodule or buffer read through the class behaves as nn.Module's own attribute
through every way torch changes one."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

import aac_torch as aac
from aac_torch.module_parts import Part


class Holder(nn.Module):
    child, scale, weight = Part(), Part(), Part()

    def __init__(self):
        super().__init__()
        self.child = nn.Linear(2, 2)
        self.register_buffer("scale", torch.tensor([1.0, 2.0]))
        self.weight = nn.Parameter(torch.ones(2))


def test_a_part_reads_what_nn_module_holds_however_it_was_changed():
    holder = Holder()
    assert holder.child is holder._modules["child"] and holder.scale is holder._buffers["scale"]
    assert holder.weight is holder._parameters["weight"]
    other = nn.Linear(2, 2)
    holder.child = other  # nn.Module.__setattr__
    assert holder.child is other
    holder.scale = torch.zeros(2)  # a buffer assigned
    assert torch.equal(holder.scale, torch.zeros(2)) and holder.scale is holder._buffers["scale"]
    holder._buffers["scale"] = torch.full((2,), 3.0)  # written directly, as per-run settings do
    assert torch.equal(holder.scale, torch.full((2,), 3.0))
    holder.to(torch.float32)  # .to() replaces every buffer
    assert holder.scale.dtype == torch.float32 and holder.scale is holder._buffers["scale"]
    holder.load_state_dict({**holder.state_dict(), "scale": torch.tensor([5.0, 6.0])})
    assert holder.scale.tolist() == [5.0, 6.0]
    copied = copy.deepcopy(holder)
    assert copied.child is copied._modules["child"] is not holder.child
    del holder.child
    with pytest.raises(AttributeError, match="'Holder' object has no attribute 'child'"):
        holder.child  # noqa: B018 - the read is the test
    assert not hasattr(holder, "child")
    holder.child = None  # plain None, as a loop without a policy: the instance's own attribute
    assert holder.child is None


def test_functional_call_sees_the_buffer_it_swaps_in():
    class Scaled(Holder):
        def forward(self):
            return self.scale * self.weight

    scaled = Scaled()
    assert torch.func.functional_call(scaled, {"scale": torch.tensor([2.0, 4.0])}, ()).tolist() == [2.0, 4.0]
    assert scaled().tolist() == [1.0, 2.0]


def test_a_part_before_nn_module_init_is_an_attribute_error():
    class Early(nn.Module):
        child = Part()

        def __init__(self):
            self.seen = hasattr(self, "child")  # before nn.Module.__init__: no dicts yet
            super().__init__()

    assert Early().seen is False


def test_the_closed_loops_parts_are_its_modules_and_follow_a_plant_put_in_by_hand():
    experiment = aac.build(aac.compose("t_final=0.1"))
    loop = experiment.system
    assert dict(loop.named_children())["plant"] is loop.plant
    assert loop.policy is None and "policy" not in loop._modules
    plant = aac.WheeledMobileRobot(a=1.2, b=0.9)
    loop.plant = plant
    assert loop.plant is plant and loop._modules["plant"] is plant
    assert torch.equal(loop.plant.theta_true, torch.tensor([1.2, 0.9]))
    loop.plant.set_theta_true(torch.tensor([[1.1, 0.8], [1.3, 1.0]]))  # register_buffer again, per run
    assert loop.plant.theta_true.shape == (2, 2)
