"""One design resolution: ``--design analytic | tuned | FILE.json`` as every sub-command and the library take it.

:func:`resolve_design` turns the name into the problem's :class:`~maglev_opt.vehicle.Controller` with gains, so
``--design X`` means the same in ``tune``, ``run``, ``certify``, ``vehicle`` and ``export``:

* ``analytic``: the worksheet's closed form (the problem's bandwidth and damping) at each channel's own plant;
  for the decentralized controller that is the module loop's closed form, ``maglev-opt analytic``'s gains;
* ``tuned``: :func:`~maglev_opt.jobs.tune.tune_controller`, which must verify (else :class:`DesignFailure`);
* a JSON file: per channel under ``channels.<name>.gains`` (what ``tune --json`` of a modal problem prints); a
  controller of one channel also takes ``gains``, ``tune.gains`` or the top level (``analytic --json``, ``run``'s
  summary, a hand-written file).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

from ..errors import DesignFailure, UsageError
from ..model.loop_model import LoopModel
from ..problem import Problem
from ..vehicle import GAIN_NAMES, Controller, channel_set

__all__ = ["DESIGN_CHOICES", "GAIN_FACTOR_CAP", "channel_loops", "resolve_design"]

DESIGN_CHOICES = "analytic|tuned|FILE.json"
_FIX = "use --design analytic, --design tuned or --design FILE.json (the JSON that analytic --json or tune --json prints)"
#: A gain from a file may be at most this factor from the channel's closed-form gain (tune.gain_range is at most 1000):
#: beyond it the loop's matrices span more than 1e12 and no floating-point check of them means anything.
GAIN_FACTOR_CAP = 1e6


def resolve_design(problem: Problem, design: str) -> Controller:
    """The problem's controller with the gains ``design`` names (see the module's docstring).

    Raises
    ------
    DesignFailure
        ``tuned`` when a channel's tuning is not verified (its result is the failure's data).
    UsageError
        A file that is missing, unreadable, not JSON, without gains for every channel, or with a gain that is not a
        finite number or is more than ``GAIN_FACTOR_CAP`` from the closed form: one line naming the file, key and fix.
    """
    from .tune import channel_closed_forms, tune_controller

    controller = channel_set(problem)
    closed = channel_closed_forms(problem, controller)
    if design == "analytic":
        return controller.with_gains([closed[c.name].vector for c in controller.channels], "analytic")
    if design == "tuned":
        result = tune_controller(problem)
        if not result.ok or result.design is None:
            raise DesignFailure(f"the tuned design is {result.status.value}; nothing verified to use "
                                "(maglev-opt tune shows why; or --design analytic, or --design FILE.json)", result.to_dict())
        return result.design
    rows = _gains_from_file(design, controller)
    for channel, row in zip(controller.channels, rows):
        _within_cap(design, channel.name, row, closed[channel.name].vector)
    return controller.with_gains(rows, Path(design).stem)


def _read(path: str):
    file = Path(path)
    if not file.is_file():
        raise UsageError(f"--design {path}: no such file and not 'analytic' or 'tuned'; fix: {_FIX}")
    try:
        return json.loads(file.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path}: cannot read the file ({exc.__class__.__name__}); fix: give a readable UTF-8 JSON file") from None
    except json.JSONDecodeError as exc:
        raise UsageError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno}); fix: {_FIX}") from None


def _gains_from_file(path: str, controller: Controller) -> list[list[float]]:
    """One [Ka, Kv, Ki, Kf] per channel of ``controller`` from the JSON file at ``path`` (SI)."""
    document = _read(path)
    if not isinstance(document, dict):
        raise UsageError(f"{path}: not a JSON object; fix: give {{\"gains\": {{\"Ka\": ..., \"Kv\": ..., \"Ki\": ..., \"Kf\": ...}}}} in SI")
    channels = document.get("channels") if isinstance(document.get("channels"), dict) else {}
    if len(controller.channels) == 1 and controller.channels[0].name not in channels:
        for where, node in (("gains", document.get("gains")), ("tune.gains", (document.get("tune") or {}).get("gains"))):
            if isinstance(node, dict):
                return [_gain_row(path, where, node)]
        if any(k in document for k in GAIN_NAMES):
            return [_gain_row(path, "", document)]
        raise UsageError(f"{path}: gains: no 'gains' object; fix: add \"gains\": {{\"Ka\": ..., \"Kv\": ..., \"Ki\": ..., \"Kf\": ...}} in SI")
    missing = [c.name for c in controller.channels if not isinstance((channels.get(c.name) or {}).get("gains"), dict)]
    if missing:
        raise UsageError(f"{path}: channels.{missing[0]}.gains: missing; fix: a {controller.structure} controller needs "
                         f"\"channels\": {{name: {{\"gains\": {{Ka, Kv, Ki, Kf}}}}}} for {', '.join(controller.names)} "
                         "(maglev-opt tune --json of the same problem prints them)")
    return [_gain_row(path, f"channels.{c.name}.gains", channels[c.name]["gains"]) for c in controller.channels]


def _gain_row(path: str, where: str, node: dict) -> list[float]:
    values = []
    for key in GAIN_NAMES:
        value = node.get(key)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            name = f"{where}.{key}" if where else key
            raise UsageError(f"{path}: {name}: expected a finite number (SI), got {value!r}; "
                             f"fix: give all of {', '.join(GAIN_NAMES)} (Ka s^2, Kv s, Ki 1/s, Kf A/m)")
        values.append(float(value))
    return values


def _within_cap(path: str, channel: str, row: list[float], closed_form) -> None:
    for key, value, reference in zip(GAIN_NAMES, row, closed_form):
        if abs(value) > GAIN_FACTOR_CAP * abs(reference):
            raise UsageError(f"{path}: gains.{key}: {value:g} is more than {GAIN_FACTOR_CAP:g} times the closed form of the "
                             f"{channel} channel ({reference:.4g}); fix: give gains within that factor of the closed form (SI)")


def channel_loops(controller: Controller, model: LoopModel) -> list[tuple[str, LoopModel, list[float]]]:
    """(label, loop model, gains) of every channel's own loop: ``model`` at the channel's plant, with its gains.

    The label is the design's name for a controller of one channel, else ``"<design> (<channel>)"``.
    """
    one = len(controller.channels) == 1
    return [(controller.design if one else f"{controller.design} ({c.name})", dataclasses.replace(model, plant=c.plant), list(g))
            for c, g in zip(controller.channels, controller.gains)]
