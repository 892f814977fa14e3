"""C code for the controller step: the law's operations as one CasADi graph, generated in double or float.

The step is straight-line code: no malloc, no recursion, no work vectors (``maglev_step_SZ_W`` is 0);
``casadi_real`` is ``float`` or ``double``. Its interface is the law's :class:`~maglev_opt.model.sampled.StepSignature`:
the module law's (state [x3], one module's [gap, velocity, acceleration]) or the law of all modules' (the loops'
integrators, every module's gap, velocity and acceleration).
"""

from __future__ import annotations

import re
import textwrap
from pathlib import Path

import casadi as ca

from ..model.sampled import ControlLaw, VehicleLaw, step_terms

STEP_NAME = "maglev_step"
C_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", "-ffp-contract=off")
#: Cortex-M4F with its single-precision FPU; -ffp-contract=off keeps a*b+c two roundings, as numpy's float32 does.
ARM_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard")

#: CasADi operation codes counted as floating-point operations of the step.
_FLOP_OPS = {"add": ca.OP_ADD, "sub": ca.OP_SUB, "mul": ca.OP_MUL, "div": ca.OP_DIV, "fmin": ca.OP_FMIN, "fmax": ca.OP_FMAX,
             "neg": ca.OP_NEG}


def step_function(law: ControlLaw | VehicleLaw, name: str = STEP_NAME) -> ca.Function:
    """CasADi Function ``name(state, <law.signature's inputs>)`` -> (state_next, <law.command_names>), coefficients embedded.

    The graph is :func:`~maglev_opt.model.sampled.step_terms`, the operations ``law.step`` evaluates in numpy:
    measurement transform, per-loop error and command, allocation, the saturation at +-coil_limit per module (a
    normal-conducting magnet's: its chopper's, :class:`~maglev_opt.model.sampled.ChopperLaw`) and the anti-windup. SI in
    (m, m/s, m/s^2), ampere-turns (and a voltage-driven chopper's volts) out.
    """
    signature = law.signature
    state = ca.SX.sym("state", signature.state)
    inputs = [ca.SX.sym(input_name, size) for input_name, size in signature.inputs]
    terms = step_terms(law, [state[j] for j in range(signature.state)], [[y[i] for i in range(y.numel())] for y in inputs],
                       None, lambda v, lo, hi: ca.fmin(ca.fmax(v, lo), hi))
    return ca.Function(name, [state, *inputs], [ca.vertcat(*t) for t in terms],
                       ["state", *(input_name for input_name, _ in signature.inputs)], ["state_next", *law.command_names])


def generate_step(law: ControlLaw | VehicleLaw, out_dir: Path, precision: str) -> list[Path]:
    """Write ``maglev_step.c`` and ``maglev_step.h`` for ``law`` in ``precision`` ("double" or "float")."""
    if precision not in ("double", "float"):
        raise ValueError(f"precision must be double or float, not {precision!r}")
    out_dir.mkdir(parents=True, exist_ok=True)
    cg = ca.CodeGenerator(f"{STEP_NAME}.c", {"with_header": True, "casadi_real": precision, "casadi_int": "int",
                                             "prefix": "maglev_", "verbose": False})
    cg.add(step_function(law, STEP_NAME))
    cg.generate(str(out_dir) + "/")
    source = out_dir / f"{STEP_NAME}.c"
    source.write_text(_mark_unused_parameters(source.read_text()))
    return [source, out_dir / f"{STEP_NAME}.h"]


_DEFINITION = re.compile(r"^[A-Za-z].*\(([^()]*)\)\s*\{\s*$")


def _mark_unused_parameters(source: str) -> str:
    """Cast every parameter of every function definition to void, so that -Wextra -Werror compiles the file.

    CasADi's generated functions take (arg, res, iw, w, mem) whether or not they use them
    (casadi issues #1875 and #2014); a (void) cast is the usual remedy and changes no code.
    """
    lines = []
    for line in source.splitlines():
        lines.append(line)
        found = _DEFINITION.match(line)
        if found and found.group(1).strip() not in ("", "void"):
            names = [re.findall(r"[A-Za-z_]\w*", p)[-1] for p in found.group(1).split(",")]
            lines.append("  " + " ".join(f"(void){n};" for n in names))
    return "\n".join(lines) + "\n"


def flop_count(law: ControlLaw | VehicleLaw) -> dict:
    """Floating-point operations per step, by kind, from the CasADi instruction list the C is generated from."""
    f = step_function(law, STEP_NAME)
    ops = [f.instruction_id(k) for k in range(f.n_instructions())]
    counts = {name: sum(1 for op in ops if op == code) for name, code in _FLOP_OPS.items()}
    counts = {k: v for k, v in counts.items() if v}
    counts["total"] = sum(counts.values())
    return counts


def step_usage(precision: str, law: ControlLaw | VehicleLaw) -> str:
    """The README text on calling the step of ``law``: one module's, or every module's at once."""
    if law.n_modules == 1:
        return _module_step_usage(precision, law)
    return _all_modules_step_usage(precision, law)


def _commands(law: ControlLaw | VehicleLaw) -> dict:
    """The README's words on the commands of ``law``: the hybrid's two coil commands, or a chopper's (:class:`ChopperLaw
    <maglev_opt.model.sampled.ChopperLaw>`): its current command, or its voltage, and what saturates them."""
    first, second = (n.removesuffix("_command") for n in law.command_names)
    ch = law.chopper
    if ch is None:
        return {"first": first, "second": second, "held": "the two commands", "unit": "module", "units": f"{first} and {second} in ampere-turns",
                "saturation": "The coil command is saturated in the step and the integrator has its anti-windup there too",
                "modal": f"the modules' coil commands are\nW^T c saturated at +-{law.coil_limit:g} A-turn each, and each channel's "
                         "integrator integrates the error its\nsaturated modules act on, (W u)_j / Kf_j (back-calculation through "
                         "the allocation)"}
    current = f"within [{ch.current_low:g}, {ch.current_high:g}] A-turn of the operating point (a whole current from 0 to I_max)"
    if ch.current_loop:
        saturation = (f"The hold takes `{first}`, the current command to the chopper's own current loop (ampere-turns of deviation, "
                      f"per magnet), saturated in the step {current}; `{second}` is the integrator's share of it. The chopper's "
                      "current loop forms and limits its own voltage. The integrator has its anti-windup in the step")
    else:
        saturation = (f"The hold takes `{first}`, the chopper's voltage (volts of deviation from R I0, per magnet): R times the "
                      f"PI's current command, saturated at [{ch.voltage_low:g}, {ch.voltage_high:g}] V (the chopper's +-V_max) "
                      f"and nowhere else (the current is the coil's state: its limit is checked, not clipped); `{second}` is "
                      "the current command the held voltage stands for. The integrator has its anti-windup in the step, on the "
                      "saturated voltage")
    modal = ("the magnets' commands are W^T c, each saturated on its own magnet, and each channel's integrator integrates the "
             "error its saturated magnets act on (back-calculation through the allocation). " + saturation)
    return {"first": first, "second": second, "held": f"{first} command", "unit": "magnet", "units": f"{first} and {second}: see below",
            "saturation": "\n".join(textwrap.wrap(saturation, 110)), "modal": "\n".join(textwrap.wrap(modal, 110))}


def _module_step_usage(precision: str, law: ControlLaw) -> str:
    """The README text on calling the module law's step."""
    c = _commands(law)
    first, second = c["first"], c["second"]
    held = c["held"] if law.chopper is None else "the " + c["held"]
    return f"""## Calling the controller step

`{STEP_NAME}.c` / `{STEP_NAME}.h` were generated by CasADi; `casadi_real` is `{precision}`.
Call it once per sample period, right after sampling the three anti-aliased sensors, and write
{held} to the hold at the next tick (the computation delay the analysis assumes):

```c
#include "{STEP_NAME}.h"
static casadi_real x3 = 0;                 /* controller state: the integrator */
void on_sample(casadi_real gap, casadi_real vel, casadi_real acc,
               casadi_real *{first}, casadi_real *{second}) {{
    casadi_real y[3] = {{gap, vel, acc}};  /* m, m/s, m/s^2 */
    casadi_real x3_next;
    const casadi_real *arg[{STEP_NAME}_SZ_ARG] = {{&x3, y}};
    casadi_real *res[{STEP_NAME}_SZ_RES] = {{&x3_next, {first}, {second}}};
    {STEP_NAME}(arg, res, 0, 0, 0);      /* no work vectors: SZ_IW = SZ_W = 0 */
    x3 = x3_next;                          /* {c["units"]} */
}}
```

{c["saturation"]}; nothing
allocates memory and nothing recurses. Compile with `{' '.join(C_FLAGS)}` (and, for a Cortex-M4F,
`{' '.join(ARM_FLAGS)}`). `controller.json` holds the discrete matrices, the coefficients and the sample rate.
"""


def _all_modules_step_usage(precision: str, law: VehicleLaw) -> str:
    """The README text on calling the step of every module (a modal controller's)."""
    nc, nm = law.n_channels, law.n_modules
    c = _commands(law)
    first, second = c["first"], c["second"]
    held = c["held"].replace("the two commands", "two commands")
    units = "modules" if law.chopper is None else "magnets"
    out = "ampere-turns out" if law.chopper is None else f"{first} and {second} out"
    return f"""## Calling the controller step (modal controller: {nc} channels, {nm} {units})

`{STEP_NAME}.c` / `{STEP_NAME}.h` were generated by CasADi; `casadi_real` is `{precision}`.
Call it once per sample period with every {c["unit"]}'s three anti-aliased sensors, and write every {c["unit"]}'s
{held} to its hold at the next tick (the computation delay the analysis assumes):

```c
#include "{STEP_NAME}.h"
static casadi_real state[{nc}];            /* the channels' integrators, zero at start */
void on_sample(const casadi_real gap[{nm}], const casadi_real vel[{nm}], const casadi_real acc[{nm}],
               casadi_real {first}[{nm}], casadi_real {second}[{nm}]) {{
    casadi_real next[{nc}];                 /* m, m/s, m/s^2 in; {out} */
    const casadi_real *arg[{STEP_NAME}_SZ_ARG] = {{state, gap, vel, acc}};
    casadi_real *res[{STEP_NAME}_SZ_RES] = {{next, {first}, {second}}};
    {STEP_NAME}(arg, res, 0, 0, 0);      /* no work vectors: SZ_IW = SZ_W = 0 */
    for (int j = 0; j < {nc}; ++j) state[j] = next[j];
}}
```

Inside the step: the channels' measurements are W y (W: `rows` in `controller.json`, one orthonormal row per
channel), each channel runs its PI with gap, velocity and acceleration feedback, {c["modal"]}. Nothing allocates memory
and nothing recurses. Compile with `{' '.join(C_FLAGS)}` (and, for a Cortex-M4F, `{' '.join(ARM_FLAGS)}`).
"""
