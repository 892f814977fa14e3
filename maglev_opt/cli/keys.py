"""``maglev-opt keys``: every problem-file key with its SI unit and default."""

from __future__ import annotations

import json
import math


def add_parser(sub, add_problem_arguments) -> None:
    p = sub.add_parser("keys", help="list every problem-file key, its unit and default")
    form = p.add_mutually_exclusive_group()
    form.add_argument("--markdown", action="store_true", help="print a Markdown table (used for the README)")
    form.add_argument("--json", action="store_true",
                      help="print one JSON list, a row per key: key, unit (SI), default (null: none), required, doc")
    p.add_argument("--quiet", action="store_true", help="accepted as on every command (keys prints no progress)")
    p.set_defaults(handler=run)


def json_rows(rows: list[dict]) -> list[dict]:
    """:func:`~maglev_opt.problem.schema_reference` as JSON: a default of "-" (none) or "required" is null, with
    ``required`` saying which; tuples are lists; a non-finite float is its string ("inf")."""
    def plain(value):
        if isinstance(value, (list, tuple)):
            return [plain(v) for v in value]
        if isinstance(value, float) and not math.isfinite(value):
            return str(value)
        return value

    out = []
    for r in rows:
        required = r["default"] == "required"
        default = None if required or r["default"] == "-" else plain(r["default"])
        out.append({"key": r["key"], "unit": r["unit"], "default": default, "required": required, "doc": r["doc"]})
    return out


def run(args) -> int:
    from ..problem import schema_reference

    rows = schema_reference()
    if args.json:
        print(json.dumps(json_rows(rows), indent=2))
    elif args.markdown:
        print("| key | SI unit | default | meaning |\n|---|---|---|---|")
        for r in rows:
            print(f"| `{r['key']}` | {r['unit']} | {r['default']} | {r['doc']} |")
    else:
        width = max(len(r["key"]) for r in rows)
        for r in rows:
            print(f"{r['key']:<{width}}  [{r['unit']}]  default {r['default']}  {r['doc']}")
    return 0
