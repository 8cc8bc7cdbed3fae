"""The plants' fixed-step integrators: one table of names, FMU codes and Exudyn solvers.

With h the internal step (it divides the communication step) and a = a(q, v) the
acceleration under the command plus g(q) (gravity compensated, as the UR controller does):

``semi-implicit-euler``  symplectic Euler: v += h a(q, v); q += h v. With friction the
                         velocity update is implicit in it (``twin.friction``).
``explicit-euler``       q += h v; v += h a(q, v), both from the start of the step.
``rk4``                  classic Runge-Kutta 4 on (q, v).

Every name means the same formulas in every plant that offers it; ``fmu_code`` is the
value of fmus/ur10e's ``integrator`` parameter, ``exudyn_solver`` the name of Exudyn's
``DynamicSolverType`` (Exudyn has no semi-implicit Euler: None).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Integrator:
    name: str
    fmu_code: int
    exudyn_solver: str | None
    summary: str


INTEGRATORS: dict[str, Integrator] = {
    i.name: i
    for i in (
        Integrator("semi-implicit-euler", 0, None, "v += h a; q += h v (implicit friction)"),
        Integrator("explicit-euler", 1, "ExplicitEuler", "q += h v; v += h a"),
        Integrator("rk4", 2, "RK44", "classic Runge-Kutta 4"),
    )
}

# A plant's scheme when none is asked for: semi-implicit Euler where it exists (stable
# with stiff friction), RK4 for Exudyn, whose explicit solvers have no symplectic scheme.
DEFAULT_INTEGRATOR = {
    "pinocchio": "semi-implicit-euler",
    "fmu": "semi-implicit-euler",
    "exudyn": "rk4",
}


def find_integrator(name: str, plant: str = "pinocchio") -> Integrator:
    """The table row of ``name``; ValueError naming the choices when ``plant`` lacks it."""
    row = INTEGRATORS.get(name)
    if row is None or (plant == "exudyn" and row.exudyn_solver is None):
        offered = [n for n, r in INTEGRATORS.items() if plant != "exudyn" or r.exudyn_solver]
        why = " (Exudyn has no semi-implicit Euler)" if plant == "exudyn" else ""
        raise ValueError(
            f"unknown integrator {name!r} for the {plant} plant; choose one of "
            f"{tuple(offered)}{why}"
        )
    return row
