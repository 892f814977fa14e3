"""The ``[controller]`` problem-file section of the digital controller: sample rate, computation delay, anti-windup."""

from __future__ import annotations

import math
from dataclasses import dataclass

from .. import units as U
from ..problem import key


@dataclass(frozen=True)
class ControllerSpec:
    sample_rate: float = key(U.ANGULAR_FREQUENCY, math.tau * 4000.0, positive=True, example='"4 kHz"',
                             doc="rate at which the digital controller samples the sensors and updates the hold (SI rad/s; write it in Hz)")
    computation_delay: int = key(int, 1, minimum=0, maximum=20,
                                 doc="whole samples between sampling the sensors and the hold taking the command (1: computed in one period)")
    anti_windup: str = key(str, "back_calculation", choices=("back_calculation", "none"),
                           doc="back_calculation: the integrator integrates the error the saturated control coil acts on "
                               "(tracking time 1/Ki); none: plain integration")
    precision: str = key(str, "double", choices=("double", "float"), doc="floating-point type of the exported C step")
    structure: str = key(str, "decentralized", choices=("decentralized", "modal"),
                         doc="decentralized: the worksheet's 12 identical module loops; modal: the gap errors transformed into the "
                             "rigid-body modes the magnets actuate, one PI loop with its own gains per mode (integral action on the "
                             "modes only, so no force-free combination drifts), commands allocated back to the modules "
                             "(physics mode: it needs the coupled rigid body)")

    @property
    def sample_rate_hz(self) -> float:
        """The rate in Hz as written: the unit system stores rad/s, and 2 pi x / (2 pi) is rounded back to 12 digits."""
        return float(f"{self.sample_rate / math.tau:.12g}")


SECTIONS = {"controller": ControllerSpec}


def controller_structure(problem) -> str:
    """The structure the problem's stages build: ``controller.structure``, except in worksheet mode.

    A modal controller is defined by the coupled rigid body's modes; worksheet mode reproduces eq. 29-32,
    where the body never acts back on the modules, so it keeps the worksheet's 12 identical loops and the
    loop model's notes say that the key was ignored (as they do for the [loop] dynamics).
    """
    return "decentralized" if problem.mode == "worksheet" else problem.section("controller").structure


def ignored_structure_note(problem) -> str | None:
    """A note when the problem asks for a structure its mode does not build (a modal controller in worksheet mode)."""
    asked = problem.section("controller").structure
    if asked != controller_structure(problem):
        return (f"worksheet mode: controller.structure = \"{asked}\" is ignored (eq. 29-32 drive the body from 12 identical "
                "module loops and the body never acts back: there are no coupled modes to control)")
    return None
