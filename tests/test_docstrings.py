"""Every public name of the library (``maglev_opt.__all__`` and :mod:`maglev_opt.api`) is documented: a docstring, and a
numpydoc Parameters section naming each parameter of a function or method that has any."""

from __future__ import annotations

import inspect
import re

import maglev_opt
import maglev_opt.api as api
from maglev_opt.problem import Problem

SECTION = re.compile(r"^\s*(\w[\w ]*)\n\s*-{3,}\s*$", re.MULTILINE)


def sections(doc: str) -> dict[str, str]:
    """numpydoc section title -> its text."""
    found = list(SECTION.finditer(doc))
    return {m.group(1).strip(): doc[m.end(): found[i + 1].start() if i + 1 < len(found) else len(doc)] for i, m in enumerate(found)}


def parameters(obj) -> list[str]:
    """The parameters a caller passes (``self`` and ``cls`` left out), ``**keys`` spelled as numpydoc writes it."""
    try:
        signature = inspect.signature(obj)
    except (TypeError, ValueError):
        return []
    prefix = {inspect.Parameter.VAR_POSITIONAL: "*", inspect.Parameter.VAR_KEYWORD: "**"}
    return [prefix.get(p.kind, "") + p.name for p in signature.parameters.values() if p.name not in ("self", "cls")]


def problems_of(name: str, obj) -> list[str]:
    """What is missing from the documentation of one function, method or class (empty when nothing)."""
    doc = inspect.getdoc(obj)
    if not doc or not doc.strip():
        return [f"{name}: no docstring"]
    if inspect.isclass(obj):
        return []
    wanted = parameters(obj)
    if not wanted:
        return []
    documented = sections(doc).get("Parameters")
    if documented is None:
        return [f"{name}: no Parameters section for {', '.join(wanted)}"]
    # numpydoc: "name : type" or "name" alone on its line; "**keys" as written in the signature.
    return [f"{name}: parameter {p} not in its Parameters section" for p in wanted
            if not re.search(rf"^\s*{re.escape(p)}\b(\s*:|\s*$|,)", documented, re.MULTILINE)]


def public_api() -> dict[str, object]:
    """Qualified name -> object of every public function and class of the library, and the methods of the API's classes."""
    out = {}
    for name in sorted(set(maglev_opt.__all__) | set(api.__all__)):
        obj = getattr(maglev_opt, name, None) if name in maglev_opt.__all__ else getattr(api, name)
        if inspect.isfunction(obj) or inspect.isclass(obj):
            out[name] = obj
    for cls in (obj for obj in list(out.values()) if inspect.isclass(obj) and obj.__module__ == api.__name__):
        for attr, member in vars(cls).items():
            if attr.startswith("_") and attr not in ("__getitem__",):
                continue
            if isinstance(member, property):
                out[f"{cls.__name__}.{attr}"] = member.fget
            elif inspect.isfunction(member):
                out[f"{cls.__name__}.{attr}"] = member
    out["Problem.with_"] = Problem.with_
    return out


def test_the_public_api_is_documented():
    missing = [p for name, obj in public_api().items() for p in problems_of(name, obj)]
    assert missing == [], "undocumented public names:\n" + "\n".join(missing)


def test_the_api_covers_every_export():
    names = public_api()
    for expected in ("load_problem", "closed_form", "tune", "certify_design", "simulate", "vehicle_study", "run",
                     "Response", "Response.plot", "Response.peak", "Response.to_dataframe", "Problem", "Problem.with_"):
        assert expected in names


def test_the_check_finds_what_is_missing():
    def bare(problem, *, channel=None):
        return problem

    def no_section(problem):
        """Something."""

    def one_missing(problem, design):
        """Something.

        Parameters
        ----------
        problem : Problem
            The problem.
        """

    def documented(problem, **keys):
        """Something.

        Parameters
        ----------
        problem : Problem
            The problem.
        **keys
            Dotted keys with ``__``.

        Returns
        -------
        None
        """

    assert problems_of("bare", bare) == ["bare: no docstring"]
    assert problems_of("no_section", no_section) == ["no_section: no Parameters section for problem"]
    assert problems_of("one_missing", one_missing) == ["one_missing: parameter design not in its Parameters section"]
    assert problems_of("documented", documented) == []
