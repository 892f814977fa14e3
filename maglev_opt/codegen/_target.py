"""The float step cross-compiled for a Cortex-M4F and run under QEMU (mps2-an386) on a recorded measurement sequence,
compared with the Python float32 law word for word."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np

from ..analysis.sampled import simulate_sampled
from ..model.sampled import ChannelLoops, ControlLaw, SampledLoop, VehicleLaw
from ._c import ARM_FLAGS, C_FLAGS, STEP_NAME
from ._firmware import firmware_sources
from ._host import static_checks

#: Largest difference, in units in the last place, the target's float results may have from Python's float32.
TARGET_ULP_BOUND = 0
TARGET_STEPS = 400


def target_toolchain() -> str | None:
    """None when the Cortex-M4 toolchain and QEMU are there, else the reason the target proof cannot run."""
    missing = [t for t in ("arm-none-eabi-gcc", "arm-none-eabi-size", "qemu-system-arm") if shutil.which(t) is None]
    if missing:
        return f"not installed: {', '.join(missing)} (Debian: gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm)"
    return None


def _ulp_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Units in the last place between float32 words (sign-magnitude mapped to a monotone integer line)."""
    def line(x):
        i = np.asarray(x, dtype=np.float32).view(np.int32).astype(np.int64)
        return np.where(i < 0, -(i & 0x7FFFFFFF), i)
    return np.abs(line(a) - line(b))


def target_proof(loop: SampledLoop | ChannelLoops, law: ControlLaw | VehicleLaw, scenario, source_dir: Path, build: Path,
                 steps: int = TARGET_STEPS) -> dict:
    """Cross-compile the float step for the Cortex-M4F, report its size, run it under QEMU on a recorded sequence: the
    step's inputs (``loop.module_sensors``) of ``steps`` samples of ``scenario`` on ``loop`` with the float32 law."""
    reason = target_toolchain()
    if reason is not None:
        return {"status": "skipped", "reason": reason}
    f32 = simulate_sampled(loop, law, scenario, horizon=steps * loop.period, step=loop.module_step(lambda *args: law.step(*args, dtype=np.float32)))
    sequence = [tuple(float(np.float32(v)) for v in row) for row in loop.module_sensors(f32.measurements[:steps])]
    work = build / "target"
    work.mkdir(parents=True, exist_ok=True)
    for f in (source_dir / "float").iterdir():
        shutil.copy(f, work / f.name)
    for name, text in firmware_sources(law, sequence, "float").items():
        (work / name).write_text(text)
    gcc = [shutil.which("arm-none-eabi-gcc"), *C_FLAGS, *ARM_FLAGS]
    obj = work / f"{STEP_NAME}.o"
    elf = work / "maglev_test.elf"
    for cmd in ([*gcc, "-c", str(work / f"{STEP_NAME}.c"), "-o", str(obj)],
                [*gcc, "--specs=nano.specs", "-nostartfiles", "-T", str(work / "mps2_an386.ld"),
                 str(work / "startup.c"), str(work / "driver.c"), str(obj), "-lm", "-o", str(elf)]):
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            return {"status": "failed", "reason": f"{' '.join(cmd)}: {done.stderr.strip()}"}
    sizes = {}
    for label, path in (("step", obj), ("test_image", elf)):
        text, data, bss = subprocess.run(["arm-none-eabi-size", str(path)], capture_output=True, text=True, check=True).stdout.splitlines()[1].split()[:3]
        sizes[label] = {"text": int(text), "data": int(data), "bss": int(bss), "flash": int(text) + int(data), "ram": int(data) + int(bss)}
    undefined = subprocess.run(["arm-none-eabi-nm", "-u", str(obj)], capture_output=True, text=True).stdout.split()
    allocators = sorted({s for s in undefined if s in ("malloc", "calloc", "realloc", "free", "alloca")})
    checks = static_checks(gcc[0], work / f"{STEP_NAME}.c", gcc[1:], work / "static")
    cmd = ["qemu-system-arm", "-M", "mps2-an386", "-cpu", "cortex-m4", "-nographic", "-monitor", "none", "-serial", "none",
           "-semihosting-config", "enable=on,target=native", "-kernel", str(elf)]
    try:
        run = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    except subprocess.TimeoutExpired:
        return {"status": "failed", "reason": "QEMU did not finish within 120 s", "sizes": sizes}
    # semihosting writes to QEMU's console, which is stderr or stdout depending on the QEMU build
    signature = law.signature
    lines = [ln.split() for ln in (run.stdout + run.stderr).splitlines() if len(ln.split()) == 1 + sum(signature.outputs)]
    if run.returncode != 0 or len(lines) != steps:
        return {"status": "failed", "reason": f"QEMU exited {run.returncode} with {len(lines)} of {steps} lines: {run.stderr.strip()[:300]}", "sizes": sizes}
    got = np.array([[int(w, 16) for w in ln[1:]] for ln in lines], dtype=np.uint32).view(np.float32)
    ref = np.empty((steps, sum(signature.outputs)), dtype=np.float32)
    state = np.zeros(signature.state, dtype=np.float32)
    cuts = np.cumsum([0, *(size for _, size in signature.inputs)])
    for k, row in enumerate(sequence):  # the recorded sequence replayed through the Python float32 law
        parts = [np.ravel(v) for v in law.step_blocks(state, [row[a:b] for a, b in zip(cuts[:-1], cuts[1:])], np.float32)]
        ref[k] = np.concatenate(parts)
        state = parts[0].astype(np.float32)
    ulp = int(np.max(_ulp_distance(got, ref)))
    passed = ulp <= TARGET_ULP_BOUND and not allocators and checks["passed"]
    return {"status": "passed" if passed else "failed", "board": "mps2-an386 (Cortex-M4F, QEMU)", "flags": list(ARM_FLAGS),
            "steps": steps, "scenario": scenario.name, "max_ulp": ulp, "ulp_bound": TARGET_ULP_BOUND,
            "bit_identical_steps": int(np.sum(np.all(got.view(np.uint32) == ref.view(np.uint32), axis=1))),
            "sizes": sizes, "flash": sizes["step"]["flash"], "ram": sizes["step"]["ram"], "stack": checks["step_stack_bytes"],
            "allocators_referenced": allocators, "static_checks": checks}
