"""Figures 7-9 of the report: offset-free tracking along the path under the course's input bias,
plus a held hover under a real 1 kg payload."""

from __future__ import annotations

import functools
from pathlib import Path

from controllers.linear_mpc import MergedLinearMPC
from controllers.offset_free import OffsetFreeMPC
from quadsim import plots
from quadsim import state as S
from quadsim.plants import Disturbance, make_plant
from quadsim.cli.common import nominal_quad
from quadsim.references import ConstantReference, LettersPath
from quadsim.runner import Run, simulate

BIAS = -0.1  # the course's input bias on every rotor
PAYLOAD = 1.0  # [kg]
FAST, SLOW = (0.1, 0.2, 0.3), (0.5, 0.6, 0.7)  # observer poles of the report


@functools.cache
def _path_run(poles: tuple[float, ...] | None) -> Run:
    """40 s of the letters on MuJoCo under the bias; poles None flies the plain linear MPC."""
    controller = MergedLinearMPC(nominal_quad()) if poles is None else OffsetFreeMPC(nominal_quad(), poles=poles)
    plant = make_plant("mujoco", disturbance=Disturbance(bias=BIAS))
    return simulate(plant, controller, LettersPath(), duration=40.0)


def path(outdir: Path) -> list[Path]:
    """Figure 7: the path flown with the bias rejected."""
    fig = plots.path_figure(_path_run(FAST), predicted_every=4.0,
                            title=f"Offset-free MPC on MuJoCo, input bias {BIAS} on every rotor, poles {FAST}")
    return [plots.save(fig, outdir / "fig7_offset_free_path.png")]


def path_states(outdir: Path) -> list[Path]:
    """Figure 8: angles, thrusts, velocities and positions with the bias rejected."""
    fig = plots.states_figure(_path_run(FAST), title=f"Offset-free MPC under bias {BIAS}, observer poles {FAST}")
    return [plots.save(fig, outdir / "fig8_offset_free_states.png")]


def poles(outdir: Path) -> list[Path]:
    """Figure 9: z under the bias for observer poles (0.1, 0.2, 0.3) and (0.5, 0.6, 0.7)."""
    runs = {f"offset-free, poles {FAST}": _path_run(FAST), f"offset-free, poles {SLOW}": _path_run(SLOW),
            "linear MPC, no observer": _path_run(None)}
    fig = plots.compare_figure(runs, states=(S.Z_DOT, S.Z), disturbance=BIAS,
                               title=f"z along the path under bias {BIAS}: slower observer poles sag further")
    return [plots.save(fig, outdir / "fig9_offset_free_poles.png")]


def payload(outdir: Path) -> list[Path]:
    """Extra: holding z = 1 m with a real 1 kg payload in MuJoCo (mass and inertia changed)."""
    start = S.make_state(position=(0.0, 0.0, 1.0))
    hold = ConstantReference((0.0, 0.0, 1.0, 0.0))
    runs = {}
    for label, controller in (("linear MPC", MergedLinearMPC(nominal_quad())), ("offset-free", OffsetFreeMPC(nominal_quad()))):
        plant = make_plant("mujoco", disturbance=Disturbance(payload=PAYLOAD))
        runs[label] = simulate(plant, controller, hold, duration=20.0, x0=start)
    d_true = -PAYLOAD * nominal_quad().params.gravity / float(sum(nominal_quad().params.thrust_gain))
    fig = plots.compare_figure(runs, states=(S.Z_DOT, S.Z), disturbance=d_true,
                               title=f"Hover at 1 m carrying an unknown {PAYLOAD:g} kg payload (MuJoCo)")
    return [plots.save(fig, outdir / "extra_offset_free_payload.png")]


FIGURES = {
    "offset-free-path": path,
    "offset-free-states": path_states,
    "offset-free-poles": poles,
    "offset-free-payload": payload,
}
