"""``estim design rig``: place N cameras where the Cramér-Rao bound of the catch is smallest.

The command turns a scenario into `estim.design.design_rig`'s plain inputs:

- the cameras keep the scenario's intrinsics and image sizes (camera i those of
  scenario camera ``i mod n``);
- the sampled throws are the scenario's throw distribution (``--throws`` draws
  from ``--seed``; one throw when the scenario has no spread), as [p, v] at
  release, seen at the scenario's frame times; the optimiser scores candidates
  on the first ``--design-throws`` of them, the constraints hold for all of
  them, and both rigs are scored on all of them;
- the motion model is the scenario's gravity and drag (known to the estimator);
- the decision time of each throw is its crossing time less the reaction time,
  ``reaction_s = --latency + the arm's move``: the time the catching arm's
  capture point needs, from rest at its ready pose, to reach the farthest
  sampled crossing with a bang-coast-bang profile at the tip speed and
  acceleration that its first three joints' limits give at the wrist's full
  reach (`sim.robot`: 150 deg/s and 1200 deg/s^2 at 1.56 m);
- the default mounting region is the bounding box of the sampled flights and the
  scenario's cameras grown by 2 m on every side, with its floor at z = 0.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import numpy as np

from estim.errors import EstimError
from estim.validation import as_int
from estim_cli.args import Subcommands
from estim_cli.outputs import Outputs

GROW_REGION_M = 2.0


def add_parser(sub: Subcommands) -> None:
    """Add ``estim design rig``."""
    design = sub.add_parser("design", help="design a rig: camera poses of the smallest crossing bound")
    dsub = design.add_subparsers(dest="design_command", required=True)
    rig = dsub.add_parser("rig", help="place N cameras where the Cramér-Rao bound of the catch is smallest")
    rig.add_argument("--scenario", default="lund2002", help="built-in scenario name or .toml path")
    rig.add_argument("--cameras", type=int, help="number of cameras N (default: the scenario's)")
    rig.add_argument("--objective", default="decision", choices=("decision", "final", "margin"),
                     help="the crossing bound at the decision time (default), from every frame, or the catch margin")
    rig.add_argument("--region", help="mounting box 'x0,y0,z0,x1,y1,z1' [m], written --region=... when x0 < 0 "
                     f"(default: the flights and the scenario's cameras grown by {GROW_REGION_M:g} m, floor z = 0)")
    rig.add_argument("--throws", type=int, help="sampled throws the rigs are scored on (default 200; 1 without spread)")
    rig.add_argument("--design-throws", type=int, default=40,
                     help="how many of them the optimiser uses (default 40)")
    rig.add_argument("--sigma-px", type=float, help="pixel noise [px] (default: the scenario's, at least 0.1)")
    rig.add_argument("--latency", type=float, default=0.0, help="processing latency [s] before the arm acts")
    rig.add_argument("--min-angle", type=float, default=5.0, help="in every frame two cameras see the ball from "
                     "directions at least this far apart [deg] (default 5; the estimators' start needs it; 0: off)")
    rig.add_argument("--seed", type=int, default=0, help="seeds the sampled throws and the optimiser")
    rig.add_argument("--starts", type=int, default=3, help="independent optimiser starts (default 3)")
    rig.add_argument("--maxiter", type=int, default=300, help="generations per start (default 300)")
    rig.add_argument("--json", type=Path, help="write the design, both objectives and the margins as JSON")
    rig.add_argument("--out", type=Path, help="write the designed rig as an estim rig file (.toml, estim.io.save_rig; "
                     "estim.io.load_rig reads it back)")
    rig.add_argument("--rrd", type=Path, help="write a Rerun recording of both rigs, the flights and the ellipses")
    rig.add_argument("--force", action="store_true", help="overwrite existing outputs")
    rig.add_argument("--quiet", action="store_true", help="no progress bar")
    rig.set_defaults(run=run)


def parse_region(text: str) -> Any:
    """The `estim.design.Region` of ``'x0,y0,z0,x1,y1,z1'``."""
    from estim.design import Region

    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 6 or not all(math.isfinite(v) for v in values):
        raise EstimError(f"--region must be six numbers 'x0,y0,z0,x1,y1,z1' [m], got {text!r}")
    return Region(values[:3], values[3:])


def sampled_states(scenario: Any, n_throws: int, seed: int) -> np.ndarray:
    """[p0, v0] (T, 6) of `n_throws` draws of the scenario's throw distribution (the nominal throw once
    when it has no spread)."""
    if not scenario.throw.is_random:
        p0, v0 = scenario.throw.nominal()
        return np.r_[p0, v0][None]
    rng = np.random.default_rng(seed)
    return np.array([np.r_[scenario.throw.sample(rng)] for _ in range(n_throws)])


def arm_move_s(crossings_m: np.ndarray) -> float:
    """The arm's move [s] to the farthest of `crossings_m` (N, 3) from its ready pose (module docstring)."""
    from sim.robot.kinematics import forward_kinematics, lund2002_T_world_base
    from sim.robot.model import ArmParameters

    arm = ArmParameters()
    ready = forward_kinematics(arm.q_ready_rad, arm, lund2002_T_world_base())[:3, 3]
    d = float(np.linalg.norm(crossings_m - ready, axis=1).max())
    v = float(arm.velocity_radps[:3].min()) * arm.reach_wrist_m
    a = float(arm.acceleration_radps2[:3].min()) * arm.reach_wrist_m
    return 2.0 * math.sqrt(d / a) if d < v * v / a else d / v + v / a


def catch_radius_m(scenario: Any) -> float:
    """The cup's inner radius less the ball's [m] (the margin objective)."""
    from sim.robot.model import ArmParameters

    return ArmParameters().cup_inner_radius_m - 0.5 * scenario.ball.diameter_m


def run(args: argparse.Namespace, outputs: Outputs) -> int:
    """Design the rig, print both rigs' objectives, write --json, --out and --rrd."""
    from estim.design import DesignProblem, Region, design_rig, evaluate_rig, intrinsics_of

    outputs.check(args.json, "--json", ".json")
    outputs.check(args.rrd, "--rrd", ".rrd")
    outputs.check(args.out, "--out", ".toml")
    design_throws = as_int(args.design_throws, "--design-throws", min=1)
    from sim.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    n_cams = len(scenario.cameras) if args.cameras is None else as_int(args.cameras, "--cameras", min=1)
    sigma_px = args.sigma_px if args.sigma_px is not None else max(scenario.noise.sigma_px, 0.1)
    states = sampled_states(scenario, 200 if args.throws is None else args.throws, args.seed)
    intrinsics = intrinsics_of(scenario.cameras, n_cams)
    common = {"sigma_px": sigma_px, "g": scenario.g, "drag_k_per_m": scenario.ball.drag_k_per_m,
              "ball_radius_m": 0.5 * scenario.ball.diameter_m}
    t_s = scenario.frame_times_s
    probe = DesignProblem(intrinsics, t_s, states, scenario.catch_plane, **common)
    reaction_s = float(args.latency) + arm_move_s(probe.crossing_p_world)
    if args.region is not None:
        region = parse_region(args.region)
    else:
        cams = np.array([c.T_world_cam[:3, 3] for c in scenario.cameras])
        region = Region.around(np.vstack([probe.flight_samples, cams]), GROW_REGION_M, floor_z_m=0.0)
    radius = catch_radius_m(scenario) if args.objective == "margin" else None
    same = n_cams == len(scenario.cameras)
    reference = scenario.cameras if same else None
    result = design_rig(intrinsics, t_s, states, scenario.catch_plane, region=region, objective=args.objective,
                        reaction_s=reaction_s, catch_radius_m=radius, reference=reference, seed=args.seed,
                        objective_throws=design_throws, n_starts=args.starts, maxiter=args.maxiter,
                        min_angle_deg=args.min_angle, progress=not args.quiet, **common)
    full = DesignProblem(intrinsics, t_s, states, scenario.catch_plane, reaction_s=reaction_s, **common)
    designed, own = result.design, result.reference
    if not same:
        own_problem = DesignProblem(intrinsics_of(scenario.cameras, len(scenario.cameras)), t_s, states,
                                    scenario.catch_plane, reaction_s=reaction_s, **common)
        own = evaluate_rig(own_problem, scenario.cameras, region, args.objective, catch_radius_m=radius,
                           min_angle_deg=args.min_angle)
    report = design_report(scenario, result, designed, own, full, reaction_s, sigma_px, args)
    print(summary_text(report))
    outputs.write_json(args.json, report)
    if args.out is not None:
        from estim.io import save_rig

        save_rig(result.cameras, outputs.staged(args.out), format="toml")
        print(f"wrote {args.out}")
    if args.rrd is not None:
        from estim.design.recording import write_design_recording

        write_design_recording(outputs.staged(args.rrd), full, scenario.cameras, result.cameras,
                               plane=scenario.catch_plane, objective=args.objective)
        outputs.say_recording(args.rrd)
    return 0


def design_report(scenario: Any, result: Any, designed: Any, own: Any, problem: Any, reaction_s: float,
                  sigma_px: float, args: argparse.Namespace) -> dict[str, Any]:
    """The JSON of a design (docs/results.md, "Rig design")."""
    def evaluation(e: Any) -> dict[str, Any] | None:
        if e is None:
            return None
        return {"objective": e.objective, "per_throw_sd_m": [float(v) for v in e.per_throw_m],
                "margins": e.margins, "feasible": e.feasible}

    ratio = designed.objective / own.objective if own is not None and own.objective else None
    return {
        "scenario": scenario.name, "objective": args.objective, "n_cameras": len(result.cameras),
        "sigma_px": sigma_px, "seed": args.seed, "min_angle_deg": args.min_angle, "throws": problem.n_throws,
        "design_throws": min(args.design_throws, problem.n_throws),
        "reaction_s": reaction_s, "decision_frames": [int(n) for n in problem.decision_frames.sum(axis=1)],
        "region": result.region.as_dict(),
        "cameras": [{"name": c.name, "K": c.K.tolist(), "T_world_cam": c.T_world_cam.tolist(),
                     "size_px": list(c.size_px)} for c in result.cameras],
        "design": evaluation(designed), "scenario_rig": evaluation(own), "design_over_scenario": ratio,
        "start_objectives": list(result.start_objectives), "n_evaluations": result.n_evaluations,
        "polished": result.polished,
    }


def summary_text(report: dict[str, Any]) -> str:
    """A few lines: the objective of each rig, their ratio, the poses and the margins."""
    unit = "catch margin" if report["objective"] == "margin" else "crossing sd"
    lines = [(f"{report['scenario']}: {report['n_cameras']} cameras, objective {report['objective']} ({unit}), "
              f"sigma {report['sigma_px']:g} px, {report['throws']} throws (design on {report['design_throws']}), "
              f"reaction {report['reaction_s']:.3f} s")]
    lines.append(f"  designed rig   {1e3 * report['design']['objective']:9.3f} mm")
    if report["scenario_rig"] is not None:
        lines.append(f"  scenario's rig {1e3 * report['scenario_rig']['objective']:9.3f} mm   "
                     f"(designed / scenario's = {report['design_over_scenario']:.3f})")
    for cam in report["cameras"]:
        T = np.array(cam["T_world_cam"])
        lines.append(f"  {cam['name']:>6}: centre {np.round(T[:3, 3], 3).tolist()} m, "
                     f"axis {np.round(T[:3, 2], 3).tolist()}")
    m = report["design"]["margins"]
    lines.append("  margins: image " + ", ".join(f"{v:.1f}" for v in m["image_px"]) + " px; clearance "
                 + ", ".join(f"{v:.3f}" for v in m["clearance_m"]) + " m; region "
                 + ", ".join(f"{v:.3f}" for v in m["region_m"]) + f" m; ray angle {m['angle_deg'][0]:.2f} deg")
    return "\n".join(lines)
