"""The exported C against the design: compiled on the host in closed loop, cross-compiled and run under QEMU, end to end."""

from __future__ import annotations

import json
import math
import shutil
import subprocess

import numpy as np
import pytest

from maglev_opt.analysis.responses import worksheet_scenarios
from maglev_opt.analysis.robustness import margins
from maglev_opt.analysis.sampled import simulate_sampled
from maglev_opt.cli.main import main
from maglev_opt.codegen import C_FLAGS, HOST_TOLERANCE, flop_count, generate_step, host_proof, static_checks, target_proof, target_toolchain
from maglev_opt.design.digital import tustin_law
from maglev_opt.jobs.analytic import analytic_study
from maglev_opt.jobs.designs import resolve_design
from maglev_opt.model.loop_model import loop_model
from maglev_opt.model.sampled import ControlLaw, sampled_loop
from problems import ROOT, WORKSHEET, worksheet

# The decentralized module controller (problems/worksheet.toml's is modal: tests/test_export_modal.py exports that one).
SHORT = ('vehicle.horizon="0.1 s"', 'scenarios.gust.horizon="0.05 s"', 'scenarios.descent.horizon="0.05 s"', 'scenarios.step.horizon="0.05 s"',
         'controller.structure="decentralized"')
TUNED = {"Ka": 6.534223824923685e-05, "Kv": 0.016166909197399094, "Ki": 567.2013501394695, "Kf": 4588638.477064946}

needs_cc = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler 'cc' on PATH")


@pytest.fixture(scope="module")
def digital():
    problem = worksheet(*SHORT)
    model = loop_model(problem)
    gains = analytic_study(problem).design.gains.vector
    loop = sampled_loop(model, 4000.0, 1)
    wc = margins(model.loop_gain(gains)).crossover_frequency
    return problem, loop, tustin_law(gains, loop.period, wc, problem.limits.coil_ampere_turns)


@pytest.fixture(scope="module")
def sources(digital, tmp_path_factory):
    _, _, law = digital
    out = tmp_path_factory.mktemp("c")
    for precision in ("double", "float"):
        generate_step(law, out / precision, precision)
    return out


def test_generated_c_has_no_allocation_recursion_or_work_vectors(sources, tmp_path):
    text = (sources / "double" / "maglev_step.c").read_text()
    for word in ("malloc", "calloc", "realloc", "free(", "alloca"):
        assert word not in text
    header = (sources / "double" / "maglev_step.h").read_text()
    assert "#define maglev_step_SZ_W 0" in header and "#define maglev_step_SZ_IW 0" in header
    assert "#define casadi_real float" in (sources / "float" / "maglev_step.h").read_text()
    # the compiler's call graph: no cycle, no allocator, every stack frame of fixed size
    if shutil.which("cc"):
        checks = static_checks("cc", sources / "double" / "maglev_step.c", C_FLAGS, tmp_path)
        assert checks["passed"] and checks["recursive_functions"] == [] and checks["allocators_called"] == []
        assert checks["step_stack_bytes"] is not None


def test_static_checks_find_recursion_and_malloc(tmp_path):
    if shutil.which("cc") is None:
        pytest.skip("no C compiler 'cc' on PATH")
    bad = tmp_path / "bad.c"
    bad.write_text("#include <stdlib.h>\nint maglev_step(int n);\nint maglev_step(int n) { int *p = malloc(4); free(p); return n ? maglev_step(n - 1) : 0; }\n")
    checks = static_checks("cc", bad, ("-std=c99", "-O0"), tmp_path / "b")
    assert not checks["passed"] and checks["recursive_functions"] == ["maglev_step"] and "malloc" in checks["allocators_called"]


def test_flop_count_is_the_hand_count(digital):
    _, _, law = digital
    # e = (y0 - Kv y1) - Ka y2: 2 mul 2 sub; Kf e; fmax, fmin; e_hat = coil / Kf; x3 + inc e_hat; Kf (x3 + fb e_hat)
    assert flop_count(law) == {"add": 2, "sub": 2, "mul": 6, "div": 1, "fmin": 1, "fmax": 1, "total": 13}


@needs_cc
def test_host_closed_loop_equals_the_python_discrete_loop(digital, sources, tmp_path):
    problem, loop, law = digital
    proof = host_proof(loop, law, worksheet_scenarios(problem), sources, tmp_path)
    assert proof["status"] == "passed"
    assert proof["max_relative_error"] <= HOST_TOLERANCE
    assert set(proof["scenarios"]) == {"gust", "descent", "step", "combined"}
    assert 0 < proof["float_max_relative_error"] <= proof["float_bound"]  # float differs, within the stated bound
    assert proof["float_vs_float32_max_relative_error"] == 0.0  # ... and equals numpy's float32 law exactly


@needs_cc
def test_host_proof_detects_a_wrong_step(digital, tmp_path):
    """The check can fail: C for a law whose Kf is off by 1e-9 does not pass as the design."""
    problem, loop, law = digital
    wrong = ControlLaw(**{**law.to_dict(), "Kf": law.Kf * (1 + 1e-9)})
    for precision in ("double", "float"):
        generate_step(wrong, tmp_path / "src" / precision, precision)
    proof = host_proof(loop, law, {"gust": worksheet_scenarios(problem)["gust"]}, tmp_path / "src", tmp_path / "build")
    assert proof["status"] == "failed" and proof["max_relative_error"] > HOST_TOLERANCE


@needs_cc
def test_generated_c_compiles_with_every_warning_as_error(sources, tmp_path):
    for precision in ("double", "float"):
        done = subprocess.run(["cc", *C_FLAGS, "-c", str(sources / precision / "maglev_step.c"), "-o", str(tmp_path / f"{precision}.o")],
                              capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        assert "-Wextra" in C_FLAGS and "-Werror" in C_FLAGS


@pytest.mark.slow
def test_cortex_m4_build_under_qemu_equals_the_float32_controller(digital, sources, tmp_path):
    reason = target_toolchain()
    if reason is not None:
        pytest.skip(reason)
    problem, loop, law = digital
    proof = target_proof(loop, law, worksheet_scenarios(problem)["step"], sources, tmp_path, steps=200)
    assert proof["status"] == "passed", proof.get("reason")
    assert proof["max_ulp"] <= proof["ulp_bound"] and proof["bit_identical_steps"] == 200
    assert 0 < proof["flash"] < 4096 and proof["ram"] < 1024
    assert proof["allocators_referenced"] == [] and proof["static_checks"]["passed"] and proof["stack"] is not None


@pytest.mark.slow
def test_cli_export_tuned_gains_end_to_end(tmp_path):
    design = tmp_path / "tuned.json"
    design.write_text(json.dumps({"gains": TUNED}))
    out = tmp_path / "export"
    code = main(["export", str(WORKSHEET), "--design", str(design), "--out", str(out), "--json", "--no-sweep", "--keep-discretized",
                 *sum((["--set", s] for s in SHORT), [])])
    summary = json.loads((out / "controller.json").read_text())
    # 4 kHz costs the tuned design its 35 deg phase margin: kept as discretized, a design failure (exit 1), everything written
    assert code == 1 and summary["status"] == "limits_not_met"
    failed = {r["name"] for r in summary["limits"] if not r["satisfied"]}
    assert "phase margin" in failed
    pm = next(r for r in summary["limits"] if r["name"] == "phase margin")
    # nominal plant: 34.54 deg (41.87 continuous); the worst model of the set is lower still
    assert math.degrees(summary["discrete"]["phase_margin"]) == pytest.approx(34.54, abs=0.05)
    assert pm["value"] <= summary["discrete"]["phase_margin"] and pm["value"] < pm["bound"]
    assert set(summary["designs"]) == {"continuous", "discretized"}
    runs = summary["anti_windup"]["runs"]
    # physics mode: on the car's 12 nonlinear magnets, the passing step scaled until a module's coil saturates
    assert summary["anti_windup"]["plant"].startswith("the car's 12 nonlinear magnets")
    assert {r["car_model"] for r in summary["limits"] if "car_model" in r} == {"linear", "nonlinear"}
    assert runs["anti_windup"]["peak_coil_command"] == 15000.0 and runs["unsaturated"]["peak_coil_command"] > 15000.0
    assert runs["no_anti_windup"]["peak_sc_current"] > runs["anti_windup"]["peak_sc_current"]  # the integrator winds up without it
    assert (out / "figures" / "anti_windup_step.svg").exists() and (out / "figures" / "z_plane.png").exists()
    assert summary["continuous"]["phase_margin_deg"] == pytest.approx(41.87, abs=0.01)
    assert summary["host"]["status"] == "passed"
    assert summary["target"]["status"] in ("passed", "skipped")
    eig = np.array([[e["re"], e["im"]] for e in summary["eigenvalues"]])
    A = np.array(summary["closed_loop"]["A"])
    assert np.max(np.hypot(eig[:, 0], eig[:, 1])) == pytest.approx(np.max(np.abs(np.linalg.eigvals(A))), rel=1e-9)
    for name in ("maglev_step.c", "maglev_step.h", "README.md", "c/float/maglev_step.c"):
        assert (out / name).exists()


def test_cli_export_bad_input_is_one_line(tmp_path, capsys):
    assert main(["export", str(WORKSHEET), "--design", str(tmp_path / "missing.json"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--design" in err and "missing.json" in err
    assert main(["export", str(WORKSHEET)]) == 2
    assert "--out" in capsys.readouterr().err
    bad = tmp_path / "nogains.json"
    bad.write_text("{}")
    assert main(["export", str(WORKSHEET), "--design", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "Ka, Kv, Ki, Kf" in capsys.readouterr().err
    assert ROOT.exists()


def test_the_sampling_delay_is_a_field_of_the_loop_model():
    """The tuner's model of the sampled loop: the hold and the computation delay, (c + 1/2) T, in the loop's delay, the
    problem untouched; the sampled loop itself is discretized from the problem's own loop model only."""
    from maglev_opt.design.sampled_tuning import sampling_model
    from maglev_opt.design.tuning import Tuner

    problem = worksheet("controller.computation_delay=2")
    model = loop_model(problem)
    shifted = sampling_model(problem, 4000.0)
    assert shifted.sampling_delay == 2.5 / 4000.0 and model.sampling_delay == 0.0
    assert shifted.loop_parameters[2] == problem.loop.delay + 2.5 / 4000.0 == shifted.delay  # exactly: no text in between
    assert shifted.structure == model.structure and shifted.plant == model.plant and shifted.loop_parameters[:2] == model.loop_parameters[:2]
    assert shifted.without_delay.sampling_delay == shifted.sampling_delay and shifted.ideal.sampling_delay == 0.0
    # a loop without delay takes the problem's Pade order for the hold's
    free = loop_model(worksheet('loop.delay="0 s"'))
    assert free.structure.pade_order == 0 and free.with_sampling(2.5e-4, 1, 2).structure.pade_order == 2
    with pytest.raises(ValueError, match="sampling delay"):
        sampled_loop(shifted, 4000.0, 2)
    with pytest.raises(ValueError, match="already"):
        shifted.with_sampling(2.5e-4, 2, 2)
    tuner = Tuner(worksheet(*SHORT), model=sampling_model(worksheet(*SHORT), 4000.0))
    assert tuner.model.delay == problem.loop.delay + 1.5 / 4000.0


def test_discrete_check_is_worst_over_the_model_set(digital):
    from maglev_opt.design.sampled_check import discrete_check

    problem, _, law = digital
    gains = [law.Ka, law.Kv, law.Ki, law.Kf]
    rows = {r["name"]: r for r in discrete_check(problem, gains, 4000.0, None, scenario_horizon=0.05)}
    assert rows["spectral_radius"]["satisfied"] and rows["spectral_radius"]["value"] < 1
    nominal_only = worksheet(*SHORT, "uncertainty.mass_min=1.0", "uncertainty.mass_max=1.0", "uncertainty.stiffness=0.0",
                             "uncertainty.current_gain=0.0")
    nominal = {r["name"]: r for r in discrete_check(nominal_only, gains, 4000.0, None, scenario_horizon=0.05)}
    assert all(r["model"] == 0 for r in nominal.values())
    # the set contains the nominal plant: its worst Ms is at least the nominal one, its phase margin at most
    assert rows["Ms"]["value"] >= nominal["Ms"]["value"] and rows["phase margin"]["value"] <= nominal["phase margin"]["value"]
    assert rows["Ms"]["model"] != 0  # a corner of the box is worse than the nominal plant
    for r in rows.values():  # decided with no tolerance
        assert r["satisfied"] == (r["value"] <= r["bound"] if r["sense"] == "upper" else r["value"] >= r["bound"]) or r["name"] == "spectral_radius"


def test_sample_rate_sweep_finds_the_lowest_rate(digital):
    """Nominal plant, one limit: the phase margin grows with the rate, so the lowest passing rate is where it crosses 35 deg."""
    from maglev_opt.design.sampled_check import channel_rate_sweep

    problem = worksheet(*SHORT, 'constraints.gust_gap="0 in"', 'constraints.descent_gap="0 in"', "constraints.max_sensitivity=0",
                        'constraints.delay_margin="0 ms"', 'constraints.coil_limit_scenarios="none"', 'constraints.phase_margin="35 deg"',
                        'limits.superconductor_ramp_rate="0 kA_turn/s"',
                        "uncertainty.mass_min=1.0", "uncertainty.mass_max=1.0", "uncertainty.stiffness=0.0", "uncertainty.current_gain=0.0")
    gains = [TUNED[k] for k in ("Ka", "Kv", "Ki", "Kf")]
    sweep = channel_rate_sweep(problem, gains, 333.37, rates=(3000.0, 4000.0, 5000.0, 8000.0))
    pm = [r["phase_margin"] for r in sweep["rows"]]
    assert pm == sorted(pm)
    # 34.54 deg at 4 kHz (below 35), more above: 5 kHz is the lowest rate from which all pass
    assert [r["limits_met"] for r in sweep["rows"]] == [False, False, True, True]
    assert sweep["lowest_rate_meeting_limits_hz"] == 5000.0 == sweep["lowest_rate_meeting_limits_nominal_hz"]


@pytest.mark.slow
def test_the_export_of_a_run_and_its_report_section(tmp_path):
    """A run's export (the tuned design here stood in for by its gains): the report shows its margins, designs and proofs.

    (Not through ``run``'s export stage: jobs/run.py follows the export_study signature separately.)"""
    from maglev_opt.jobs.export import export_study
    from maglev_opt.jobs.run_result import StageRecord
    from maglev_opt.report.html import write_report
    from maglev_opt.report.run_figures import run_driver, stage_figures

    problem = worksheet(*SHORT, 'controller.sample_rate="4 kHz"')
    study = run_driver(problem, tmp_path)
    tuned = resolve_design(problem, "analytic").with_gains([[TUNED[k] for k in ("Ka", "Kv", "Ki", "Kf")]], "tuned")
    result = export_study(problem, tuned, tmp_path / "export", sweep_rates=(4000.0, 12000.0), retune="never")
    assert result.status == "limits_not_met" and not next(r for r in result.limits if r["name"] == "phase margin")["satisfied"]  # 4 kHz costs the 35 deg
    study.result.export = result
    study.result.stages["export"] = StageRecord("failed", "tuned design at 4000 Hz: limits_not_met (phase margin)", 1)
    study.result.figures += stage_figures("export", study.result, study.figures_dir)
    ex = study.result.to_dict()["export"]
    assert ex["design"] == "tuned" and ex["sample_rate_hz"] == 4000.0 and (tmp_path / "export" / "maglev_step.c").exists()
    assert {f.name for f in study.result.figures} == {"sample_rate_sweep", "anti_windup_step", "z_plane"}
    html = write_report(study.result, tmp_path).read_text()
    section = html.split('<section id="export">', 1)[1].split("</section>", 1)[0]
    assert 'data-path="export/discrete/phase_margin"' in section and 'data-path="export/continuous/phase_margin"' in section
    assert "not met" in section and 'data-figure="sample_rate_sweep"' in section
    assert f"{math.degrees(ex['discrete']['phase_margin']):.4g} deg" in section


def test_an_unstable_sampled_loop_exits_1_with_one_line(tmp_path, capsys):
    """The faithful worksheet's closed form at 4 kHz: the sampled loop is unstable, so there are no margins to print
    (the table once read a discretization's missing Ms and exited 4)."""
    from maglev_opt.cli.main import main
    from problems import WORKSHEET

    code = main(["export", str(WORKSHEET), "--design", "analytic", "--no-sweep", "--out", str(tmp_path), "--set", 'model.mode="worksheet"',
                 "--set", 'controller.structure="decentralized"'])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and "the sampled loop is unstable at 4000 Hz" in err[-1], err
    assert (tmp_path / "controller.json").exists(), "the C and its record are written first"


@pytest.mark.slow
def test_cli_export_of_the_worksheet_meets_every_sampled_limit_by_default(tmp_path, capsys):
    """`maglev-opt export problems/worksheet.toml` (the modal controller, the closed form): the discretized design misses
    limits on the sampled loop at 4 kHz, so the gains are tuned against it; the C is that design, every limit is met
    (the channels' on the sampled loop and the car's per module) and the proofs pass: exit 0."""
    out = tmp_path / "export"
    code = main(["export", str(WORKSHEET), "--out", str(out), "--json", "--no-sweep",
                 *sum((["--set", s] for s in SHORT[:-1]), [])])  # SHORT without its decentralized override
    summary = json.loads((out / "controller.json").read_text())
    assert code == 0, capsys.readouterr().err
    assert summary["structure"] == "modal" and summary["status"] == "ok" and summary["design"] == "analytic"
    assert not all(r["satisfied"] for r in summary["designs"]["discretized"]["limits"])
    assert summary["exported"] == "tuned_for_sampling" and summary["designs"]["tuned_for_sampling"]["verified"]
    assert summary["gains"] == summary["designs"]["tuned_for_sampling"]["gains"]
    for row in summary["limits"]:  # decided here, from value, bound and sense alone
        ok = row["value"] < row["bound"] if row["name"].endswith("spectral_radius") else (
            row["value"] <= row["bound"] if row["sense"] == "upper" else row["value"] >= row["bound"])
        assert ok and row["satisfied"], row
    assert {r["car_model"] for r in summary["limits"] if "car_model" in r} == {"linear", "nonlinear"}
    assert summary["host"]["status"] == "passed" and summary["target"]["status"] in ("passed", "skipped")


def test_cli_export_design_is_resolved_as_every_sub_command_resolves_it(monkeypatch, tmp_path):
    """`export --design tuned` is :func:`resolve_design`'s tuned controller (tune_controller: every channel, with the
    vehicle modes), and the CLI's retune flags reach the job; the job itself is stood in for here."""
    import types

    import maglev_opt.jobs.export as export_job
    import maglev_opt.jobs.tune as tune_job
    from maglev_opt.errors import DesignFailure
    from maglev_opt.vehicle import channel_set

    problem = worksheet(*SHORT)
    tuned = channel_set(problem).with_gains([[TUNED[k] for k in ("Ka", "Kv", "Ki", "Kf")]], "tuned")
    monkeypatch.setattr(tune_job, "tune_controller", lambda problem, **kw: types.SimpleNamespace(ok=True, design=tuned))
    seen = []

    def stand_in(problem, controller, out_dir, **options):
        seen.append((controller, options))
        raise DesignFailure("stand-in")

    monkeypatch.setattr(export_job, "export_study", stand_in)
    sets = sum((["--set", s] for s in SHORT), [])
    for flags, retune in (([], "when_needed"), (["--keep-discretized"], "never"), (["--retune"], "always")):
        assert main(["export", str(WORKSHEET), "--design", "tuned", "--out", str(tmp_path), *flags, *sets]) == 1
        controller, options = seen[-1]
        assert controller == tuned and options["retune"] == retune
    with pytest.raises(SystemExit):  # one or the other
        main(["export", str(WORKSHEET), "--out", str(tmp_path), "--retune", "--keep-discretized", *sets])


@needs_cc
def test_the_host_proof_checks_the_c_at_every_sample_and_the_oracle_on_a_window(digital, sources, tmp_path):
    """law_disagreement: the Python law at the inputs the C met, every sample; a step off by 1e-9 differs at (nearly)
    every sample, the true C at none; the per-sample oracle agrees with the law at all samples on its window."""
    from maglev_opt.codegen import ORACLE_WINDOW, c_step, compile_host, law_disagreement, recording

    problem, loop, law = digital
    gust = worksheet_scenarios(problem)["gust"]
    step = recording(c_step(compile_host(sources, "double", tmp_path), "double", law))
    run = simulate_sampled(loop, law, gust, step=step)
    found = law_disagreement(law, step.calls, np.float64)
    assert len(step.calls) == len(run.t) and found["relative_error"] == 0.0 and found["samples_differing"] == 0
    assert found["oracle_equal"] and found["oracle_window"] == min(ORACLE_WINDOW, len(run.t))
    wrong = ControlLaw(**{**law.to_dict(), "Kf": law.Kf * (1 + 1e-9)})
    off = law_disagreement(wrong, step.calls, np.float64)
    assert off["relative_error"] > HOST_TOLERANCE and off["samples_differing"] > len(run.t) // 2
