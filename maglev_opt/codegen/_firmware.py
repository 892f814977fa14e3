"""The bare-metal Cortex-M4 test harness around the step: startup, linker script, semihosting output.

Only for the emulated proof on an MPS2-AN386 board (:mod:`._target`); firmware calls the step alone.
"""

from __future__ import annotations

import math

from ..model.sampled import ControlLaw, VehicleLaw
from ._c import STEP_NAME


def firmware_sources(law: ControlLaw | VehicleLaw, sequence: list[tuple[float, ...]], precision: str) -> dict[str, str]:
    """The emulated-board harness: runs the step on a recorded measurement sequence and prints every result's bits.

    Each row of ``sequence`` is the step's measurement inputs one after the other (``law.signature``: the module
    law's gap, velocity, acceleration; the law of all modules' every gap, then every velocity, then every
    acceleration). Each line printed is ``k state_next... coil... sc...`` as hexadecimal IEEE-754 words, written by
    semihosting; the program exits through semihosting with status 0.
    """
    signature = law.signature
    n_state, n_out = signature.state, signature.outputs[1]
    blocks = tuple(size for _, size in signature.inputs)
    word = "uint32_t" if precision == "float" else "uint64_t"
    literal = (lambda v: f"{v!r}f") if precision == "float" else (lambda v: repr(v))
    rows = ",\n".join("  {" + ", ".join(literal(float(v)) for v in row) + "}" for row in sequence)
    for v in (x for row in sequence for x in row):
        if not math.isfinite(v):
            raise ValueError("the recorded sequence is not finite")
    offsets = [sum(blocks[:i]) for i in range(len(blocks))]
    args = ", ".join(["state", *(f"sequence[k] + {o}" for o in offsets)])
    words = 1 + n_state + 2 * n_out
    driver = f"""/* Test harness for the MPS2-AN386 (Cortex-M4F) under QEMU: semihosting output, no C library I/O. */
#include <stdint.h>
#include <string.h>
#include "{STEP_NAME}.h"

#define STEPS {len(sequence)}
#define N_STATE {n_state}
#define N_OUT {n_out}
static const casadi_real sequence[STEPS][{sum(blocks)}] = {{
{rows}
}};

static int semihost(int op, const void *arg) {{
  register int r0 __asm__("r0") = op;
  register const void *r1 __asm__("r1") = arg;
  __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
  return r0;
}}

static char line[{words * 17 + 8}];
static int put_hex(int at, {word} bits) {{
  static const char digits[] = "0123456789abcdef";
  for (int i = (int)sizeof bits * 2 - 1; i >= 0; --i) line[at++] = digits[(bits >> (4 * i)) & 0xF];
  line[at++] = ' ';
  return at;
}}

static {word} bits_of(casadi_real v) {{ {word} b; memcpy(&b, &v, sizeof b); return b; }}

int main(void) {{
  static casadi_real state[N_STATE], state_next[N_STATE], coil[N_OUT], sc[N_OUT];
  for (int k = 0; k < STEPS; ++k) {{
    const casadi_real *arg[{STEP_NAME}_SZ_ARG] = {{{args}}};
    casadi_real *res[{STEP_NAME}_SZ_RES] = {{state_next, coil, sc}};
    {STEP_NAME}(arg, res, 0, 0, 0);
    int at = 0;
    at = put_hex(at, ({word})k);
    for (int i = 0; i < N_STATE; ++i) at = put_hex(at, bits_of(state_next[i]));
    for (int i = 0; i < N_OUT; ++i) at = put_hex(at, bits_of(coil[i]));
    for (int i = 0; i < N_OUT; ++i) at = put_hex(at, bits_of(sc[i]));
    line[at - 1] = '\\n';
    line[at] = 0;
    semihost(0x04, line); /* SYS_WRITE0 */
    memcpy(state, state_next, sizeof state);
  }}
  semihost(0x18, (const void *)0x20026u); /* SYS_EXIT, ADP_Stopped_ApplicationExit (AArch32: the reason itself) */
  for (;;) {{}}
}}
"""
    startup = """/* Minimal Cortex-M4F startup: vector table, .bss cleared, FPU enabled, then main. */
#include <stdint.h>
extern uint32_t _estack, __bss_start__, __bss_end__;
int main(void);
void Reset_Handler(void);
__attribute__((noinline)) static void start(void) { (void)main(); for (;;) {} }
void Reset_Handler(void) {
  for (uint32_t *p = &__bss_start__; p < &__bss_end__; ++p) *p = 0;
  *(volatile uint32_t *)0xE000ED88u |= 0xFu << 20; /* CPACR: full access to CP10 and CP11 (the FPU) */
  __asm__ volatile("dsb\\n isb");
  start();
}
__attribute__((section(".isr_vector"), used))
static const void *const vectors[16] = {(void *)&_estack, (void *)Reset_Handler};
"""
    linker = """MEMORY {
  FLASH (rx)  : ORIGIN = 0x00000000, LENGTH = 4M
  RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 4M
}
_estack = ORIGIN(RAM) + LENGTH(RAM);
SECTIONS {
  .text : { KEEP(*(.isr_vector)) *(.text*) *(.rodata*) } > FLASH
  .ARM.exidx : { *(.ARM.exidx*) } > FLASH
  .data : { *(.data*) } > RAM   /* loaded by QEMU at its address: nothing to copy */
  .bss (NOLOAD) : { __bss_start__ = .; *(.bss*) *(COMMON) . = ALIGN(4); __bss_end__ = .; } > RAM
}
"""
    return {"driver.c": driver, "startup.c": startup, "mps2_an386.ld": linker}
