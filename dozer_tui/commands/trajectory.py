"""`dozer-tui trajectory export | show`: the reference paths from the command line."""

from __future__ import annotations

import math
from pathlib import Path

from core.config import build_config, overrides_at
from core.lab import Floor
from core.trajectory import Trajectory, TrajectoryError, builtin_names, check_drivable, export_csv, load_trajectory
from core.trajectory.closure import DEFAULT_TOLERANCE, ClosureTolerance
from core.trajectory.design import element_size
from core.trajectory.drivability import curvature_limit_1pm, describe_closure
from core.trajectory.landxml import write_landxml
from core.trajectory.pointfile import DEFAULT_MAX_RESIDUAL_M
from core.trajectory.transform import floor_misfit, for_run, transform_of

from ..options import add_transform_arguments, bounded


def _add_source(parser, names: str) -> None:
    parser.add_argument("trajectory", metavar="NAME|FILE",
                        help=f"built-in ({names}), a point file or a LandXML file (.xml)")
    parser.add_argument("--alignment", default="", metavar="NAME",
                        help="the alignment of a LandXML file that holds several")
    parser.add_argument("--max-residual", type=bounded("--max-residual"), default=DEFAULT_MAX_RESIDUAL_M,
                        metavar="M", help="a point file's point may lie this far from the fitted "
                                          f"alignment (default {DEFAULT_MAX_RESIDUAL_M} m)")
    parser.add_argument("--closure-tol-m", type=bounded("--closure-tol-m"), default=DEFAULT_TOLERANCE.m,
                        metavar="M", help="a path whose end is this close to its start is a closed loop "
                                          f"(default {DEFAULT_TOLERANCE.m} m, as [run] closure_tol_m)")
    parser.add_argument("--closure-tol-rad", type=bounded("--closure-tol-rad"),
                        default=DEFAULT_TOLERANCE.rad, metavar="RAD",
                        help=f"the same for its heading (default {DEFAULT_TOLERANCE.rad} rad, as [run] "
                             f"closure_tol_rad)")
    add_transform_arguments(parser)


def register(subparsers) -> None:
    names = ", ".join(builtin_names())
    parser = subparsers.add_parser("trajectory", help="export or describe a reference trajectory",
                                   description=f"Built-in trajectories ({names}), point files and "
                                               "LandXML alignments.")
    sub = parser.add_subparsers(dest="trajectory_command", metavar="ACTION", required=True)

    export = sub.add_parser("export", help="write the point list as CSV, or the alignment as LandXML",
                            description="OUTFILE.xml: the elements as a LandXML 1.2 alignment (metres, "
                                        "radians); otherwise s_m,e_m,n_m,heading_rad,curvature_1pm,segment "
                                        "every SPACING metres.")
    _add_source(export, names)
    export.add_argument("outfile", metavar="OUTFILE", help="CSV or LandXML (.xml) file to write")
    export.add_argument("--spacing", type=bounded("--spacing"), default=0.1, metavar="M",
                        help="CSV point spacing in metres (default 0.1)")
    export.set_defaults(func=_export)

    show = sub.add_parser("show", help="length, closure, radius, drivability, elements and fit residuals",
                          description="Describe a trajectory.")
    _add_source(show, names)
    show.set_defaults(func=_show)


def _load(args) -> Trajectory:
    """The trajectory, closed within --closure-tol-m/-rad, brought onto the default lab floor as
    --stations, --scale, --place say."""
    given = {f"trajectory.{k}": getattr(args, k) for k in ("stations", "scale", "place")
             if getattr(args, k, None) is not None}
    cfg = build_config(overrides=overrides_at(given))
    return for_run(load_trajectory(args.trajectory, args.alignment, args.max_residual, _tolerance(args)),
                   cfg)


def _tolerance(args) -> ClosureTolerance:
    return ClosureTolerance(args.closure_tol_m, args.closure_tol_rad)


def _export(args) -> int:
    traj = _load(args)
    if Path(args.outfile).suffix.lower() == ".xml":
        elements = traj.elements()
        if elements is None:
            raise TrajectoryError(f"{traj.source} is a list of points, not lines, clothoids and arcs: "
                                  f"export it as CSV")
        (e0, n0, th0), specs = elements
        write_landxml(args.outfile, traj.name, (0.0, 0.0, th0), specs, origin=(e0, n0))
    else:
        export_csv(traj, args.outfile, spacing_m=args.spacing)
    print(args.outfile)
    return 0


def _drivability(traj: Trajectory) -> str:
    cfg = build_config()
    limit = f"tightest radius {1.0 / curvature_limit_1pm(cfg):.3f} m at {cfg.run.speed_mps:g} m/s"
    try:
        check_drivable(traj, cfg)
    except TrajectoryError as exc:
        return f"no ({limit}): {str(exc).split(': ', 1)[-1]}"
    return f"yes ({limit}, default config)"


def _on_floor(traj: Trajectory) -> str:
    floor = Floor.of(build_config())
    why = floor_misfit(traj, floor)
    return f"fits ({floor.describe()}, default config)" if not why else f"does not fit: {why}"


def describe(traj: Trajectory, tol: ClosureTolerance = DEFAULT_TOLERANCE) -> str:
    """The `show` text: summary lines, the fit or file the elements come from, the element table;
    tol: the closure tolerance the trajectory was loaded with."""
    e0, n0, e1, n1 = traj.bounding_box()
    r = traj.min_radius_m()
    lines = [
        f"trajectory    {traj.name} ({traj.source})",
        f"length        {traj.length_m:.6f} m",
        f"closed        {describe_closure(traj, tol)}",
        *([f"closure       {traj.closure.adjustment()}"] if traj.closure is not None else []),
        f"guided point  {traj.guided_point}",
        f"min radius    {'inf' if math.isinf(r) else f'{r:.4f}'} m",
        f"drivable      {_drivability(traj)}",
        f"bounding box  E {e0:.4f} .. {e1:.4f} m, N {n0:.4f} .. {n1:.4f} m ({e1 - e0:.3f} x {n1 - n0:.3f} m)",
        f"lab floor     {_on_floor(traj)}",
        f"digest        {traj.digest()}",
    ]
    design = traj.design
    if design is not None:
        a = design.alignment
        lines.append(f"elements      {len(a.specs)}, {design.how}")
        if design.units:
            lines.append(f"units         {design.units}, converted to metres")
        if a.rms_m is not None:
            lines.append(f"fit residual  RMS {a.rms_m * 1e3:.3f} mm, max {a.max_m * 1e3:.3f} mm at line "
                         f"{design.worst_line} ({a.n_points} points)")
    t = transform_of(traj)
    if t is not None:
        lines.append(f"from design   {t.describe()}")
    # a road brought onto the floor: each element's design station and design E, N at its start
    design_head = f" {'design_sta_m':>13} {'design_e_m':>13} {'design_n_m':>13}" if t is not None else ""
    lines += ["", f"{'kind':<9} {'start_m':>9} {'length_m':>9}{design_head} {'kappa_start':>12} "
                  f"{'kappa_end':>10}  size"]
    for row in traj.segment_table():
        size = element_size(row["kind"], row["length_m"], row["kappa_start"], row["kappa_end"])
        design_sta = ""
        if t is not None:
            de, dn = t.to_design(*traj.pose_at(row["start_m"])[:2])
            design_sta = f" {float(t.design_station(row['start_m'])):13.3f} {float(de):13.3f} {float(dn):13.3f}"
        lines.append(f"{row['kind']:<9} {row['start_m']:9.4f} {row['length_m']:9.4f}{design_sta} "
                     f"{row['kappa_start']:12.4f} {row['kappa_end']:10.4f}  {size}".rstrip())
    return "\n".join(lines)


def _show(args) -> int:
    print(describe(_load(args), _tolerance(args)))
    return 0
