"""``maglev-opt certify``: decay rate, H-inf bounds and the robust box of a design, each proven in exact arithmetic."""

from __future__ import annotations

import sys

# The design, the model and the certificate job (cvxpy) are imported in the functions that use them: building
# the parser (--help) imports no numerics.



def add_parser(sub, add_problem_arguments) -> None:
    p = sub.add_parser("certify", help="LMI certificates (decay rate, H-inf, robust box) verified in exact rational arithmetic")
    add_problem_arguments(p)
    p.add_argument("--design", default="analytic", metavar="analytic|tuned|FILE.json",
                   help="where the gains come from (default analytic); FILE.json is any JSON with a gains object")
    p.set_defaults(handler=run)


def run(args) -> int:
    from ..jobs.certify import certify_controller
    from ..jobs.designs import resolve_design
    from .main import emit, load_study_problem

    problem = load_study_problem(args)
    controller = resolve_design(problem, args.design)  # the same design as every sub-command's
    certificate = certify_controller(problem, controller)
    studies = certificate.loops
    result = certificate.to_dict()
    if len(studies) == 1:
        (study,) = studies.values()
        text = lambda: study.text(problem.display)  # noqa: E731
    else:
        result = dict(result, structure=controller.structure,
                      scope="each channel's loop at its own plant; the coupled car: maglev-opt vehicle")
        text = lambda: "\n\n".join(f"channel {name}:\n{st.text(problem.display)}"  # noqa: E731
                                    for name, st in zip(controller.names, studies.values()))
    emit(args, problem, result, text)
    if certificate.certified:
        return 0
    parts = []
    for name, st in zip(controller.names, studies.values()):
        if st.certified:
            continue
        d = st.to_dict()
        z = d["offending_eigenvalue"]
        where = f"channel {name}: " if len(studies) > 1 else ""
        parts.append(f"{where}{', '.join(d['failed'])}): offending eigenvalue {z['re']:.6g}{z['im']:+.6g}j rad/s ({z['where']}")
    print(f"maglev-opt: not certified ({'; '.join(parts)})", file=sys.stderr)
    return 1
