"""One design through the sweep's path and the pure check gives the same Ms, margins and peaks, to the last digit (one
implementation of each: the sweep calls the check's peaks and margins, with the exact delay and its accurate delay model)."""

from __future__ import annotations

from maglev_opt.analysis.responses import worksheet_scenarios
from maglev_opt.design.analytic import closed_form_design
from maglev_opt.design.tuning import Tuner
from maglev_opt.model.loop_model import loop_model
from maglev_opt.sweep import design_figures
from problems import worksheet

#: Every limit the check can evaluate, each with a bound, on the nominal plant alone (one model).
ALL_LIMITS = ('constraints.gust_gap="0.01 in"', 'constraints.descent_gap="1 in"', 'constraints.step_gap="1 in"',
              'constraints.combined_gap="1 in"', "constraints.max_sensitivity=2.0", 'constraints.phase_margin="30 deg"',
              'constraints.delay_margin="0.1 ms"', "constraints.gain_margin_upper=1.5", "constraints.gain_margin_lower=0.5",
              "uncertainty.mass_min=1.0", "uncertainty.mass_max=1.0", "uncertainty.stiffness=0.0", "uncertainty.current_gain=0.0",
              )


def test_sweep_path_and_tune_path_agree_to_the_last_digit():
    problem = worksheet(*ALL_LIMITS)
    tuner = Tuner(problem)
    assert tuner.all_factors == [(1.0, 1.0, 1.0)]
    plant = tuner.model.plant
    # The closed form: stable, and it breaks some of the limits (the comparison holds either way).
    gains = closed_form_design(plant.mass, plant.stiffness, plant.current_gain, problem.spec.damping, problem.spec.bandwidth).gains.vector
    check = {c.name: c.value for c in tuner.posing.check(gains).limits}
    model = loop_model(problem)
    row = design_figures(model, worksheet_scenarios(problem), None, gains, model.plant)
    pairs = {"Ms": "Ms", "phase margin": "phase_margin", "delay margin": "delay_margin",
             "upper gain margin": "gain_margin_upper", "lower gain margin": "gain_margin_lower"}
    for scenario in ("gust", "descent", "step", "combined"):
        pairs[f"peak gap error, {scenario}"] = f"{scenario}_peak_gap_error"
        pairs[f"peak coil current, {scenario}"] = f"{scenario}_peak_coil_current"
    assert set(pairs) <= set(check), sorted(check)
    for limit, column in pairs.items():
        assert row[column] == check[limit], (limit, row[column], check[limit])


def test_the_gap_floor_and_the_force_law_are_written_once():
    """The floor under the force law's gap and K I^2 / z^2 each have one definition (model.magnet); every simulator
    (the module, the car, the sampled car, the sampled module) calls them."""
    import re
    from pathlib import Path

    import maglev_opt

    package = Path(maglev_opt.__file__).parent
    sources = {p: p.read_text() for p in package.rglob("*.py")}
    floors = [(p.name, line) for p, text in sources.items() for line in text.splitlines() if "0.5 * CONTACT" in line]
    assert len(floors) == 1 and floors[0][0] == "magnet.py", floors
    # the law itself, x * y**2 / z**2 written out, only in model/magnet.py; its inverse for K, the operating point's
    # arithmetic, only in PlantSpec.magnet_at_rest (problem.py: the schema's magnet checks need it without the numerics)
    laws = [(p.name, m.group(0)) for p, text in sources.items() for m in re.finditer(r"\w+ \* [\w()+ ]+\*\*\s?2 / [\w()+ -]+\*\*\s?2", text)]
    assert ("magnet.py", "magnet_constant * ampere_turns**2 / gap**2") in laws and {name for name, _ in laws} == {"magnet.py", "problem.py"}, laws
    at_rest = sources[package / "problem.py"].split("def magnet_at_rest", 1)[1].split("\n    def ", 1)[0].split("\n@dataclass", 1)[0]
    assert all(law in at_rest for name, law in laws if name == "problem.py"), laws
