"""`dozer-tui trajectory export | show`: the reference paths from the command line."""

from __future__ import annotations

import math

from core.trajectory import Trajectory, builtin_names, export_csv, load_trajectory

from ..options import bounded


def register(subparsers) -> None:
    names = ", ".join(builtin_names())
    parser = subparsers.add_parser("trajectory", help="export or describe a reference trajectory",
                                   description=f"Built-in trajectories ({names}) and point files.")
    sub = parser.add_subparsers(dest="trajectory_command", metavar="ACTION", required=True)

    export = sub.add_parser("export", help="write the point list as CSV",
                            description="Write s_m,e_m,n_m,heading_rad,curvature_1pm,segment every "
                                        "SPACING metres.")
    export.add_argument("trajectory", metavar="NAME|FILE", help=f"built-in ({names}) or a point file")
    export.add_argument("outfile", metavar="OUTFILE", help="CSV file to write")
    export.add_argument("--spacing", type=bounded("--spacing"), default=0.1, metavar="M",
                        help="point spacing in metres (default 0.1)")
    export.set_defaults(func=_export)

    show = sub.add_parser("show", help="length, closure, minimum radius, bounding box and segment table",
                          description="Describe a trajectory.")
    show.add_argument("trajectory", metavar="NAME|FILE", help=f"built-in ({names}) or a point file")
    show.set_defaults(func=_show)


def _export(args) -> int:
    traj = load_trajectory(args.trajectory)
    export_csv(traj, args.outfile, spacing_m=args.spacing)
    print(args.outfile)
    return 0


def describe(traj: Trajectory) -> str:
    """The `show` text: summary lines and the segment table."""
    e0, n0, e1, n1 = traj.bounding_box()
    r = traj.min_radius_m()
    lines = [
        f"trajectory    {traj.name} ({traj.source})",
        f"length        {traj.length_m:.6f} m",
        f"closed        {'yes' if traj.closed else 'no'}",
        f"guided point  {traj.guided_point}",
        f"min radius    {'inf' if math.isinf(r) else f'{r:.4f}'} m",
        f"bounding box  E {e0:.4f} .. {e1:.4f} m, N {n0:.4f} .. {n1:.4f} m ({e1 - e0:.3f} x {n1 - n0:.3f} m)",
        f"digest        {traj.digest()}",
        "",
        f"{'kind':<9} {'start_m':>9} {'length_m':>9} {'kappa_start':>12} {'kappa_end':>10}",
    ]
    for row in traj.segment_table():
        lines.append(f"{row['kind']:<9} {row['start_m']:9.4f} {row['length_m']:9.4f} "
                     f"{row['kappa_start']:12.4f} {row['kappa_end']:10.4f}")
    return "\n".join(lines)


def _show(args) -> int:
    print(describe(load_trajectory(args.trajectory)))
    return 0
