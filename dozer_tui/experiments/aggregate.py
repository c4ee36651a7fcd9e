"""Over the seeds of a sweep: mean, sd and the 95 % interval per parameter combination and
profile, as a file, a text table and plots against each swept parameter.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from core.analysis import CELL_KEYS
from core.files import atomic_write, atomic_write_text

from .plan import SweepParam
from .results import RESULT_FIGURES


def _float(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return float("nan")


def aggregate(rows: list[dict], param_names: Sequence[str],
              figures: Sequence[str] = tuple(RESULT_FIGURES)) -> list[dict]:
    """Per parameter combination and profile, over the seeds of the completed runs: n, failed,
    and per figure mean, sd (n - 1) and the 95 % interval (t distribution) lo / hi."""
    import numpy as np
    from scipy import stats

    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault((*(row[n] for n in param_names), row["profile"]), []).append(row)
    out = []
    for key, members in groups.items():
        ok = [r for r in members if r["status"] == "completed"]
        agg: dict[str, Any] = dict(zip((*param_names, "profile"), key))
        agg.update(n=len(ok), failed=len(members) - len(ok))
        for fig in figures:
            v = np.array([_float(r[fig]) for r in ok])
            v = v[np.isfinite(v)]
            mean = float(v.mean()) if v.size else float("nan")
            sd = float(v.std(ddof=1)) if v.size > 1 else float("nan")
            half = float(stats.t.ppf(0.975, v.size - 1) * sd / math.sqrt(v.size)) \
                if v.size > 1 else float("nan")
            base = fig.removesuffix("_mm")
            agg[f"{base}_mean_mm"], agg[f"{base}_sd_mm"] = mean, sd
            agg[f"{base}_ci95_lo_mm"], agg[f"{base}_ci95_hi_mm"] = mean - half, mean + half
        out.append(agg)
    return out


def write_aggregate(path: Path, table: list[dict]) -> None:
    """aggregate.csv, replaced atomically (a full disk leaves the last one whole)."""
    if not table:
        return
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=list(table[0]), lineterminator="\n")
    writer.writeheader()
    for row in table:
        writer.writerow({k: (f"{v:.4f}" if isinstance(v, float) and math.isfinite(v)
                             else "" if isinstance(v, float) else v) for k, v in row.items()})
    atomic_write_text(path, out.getvalue())


def format_aggregate(table: list[dict], param_names: Sequence[str]) -> str:
    """The aggregate as a text table: mean and 95 % interval of the total RMS, measured and true."""
    head = [*param_names, "profile", "n", "fail", "measured total [mm]", "true total [mm]"]

    def cell(row: dict, base: str) -> str:
        m, lo, hi = (row[f"{base}_{s}_mm"] for s in ("mean", "ci95_lo", "ci95_hi"))
        if not math.isfinite(m):
            return "-"
        return f"{m:.2f} [{lo:.2f}, {hi:.2f}]" if math.isfinite(lo) else f"{m:.2f}"

    lines = [[*(str(r[n]) for n in param_names), r["profile"], str(r["n"]), str(r["failed"]),
              cell(r, "rms_total"), cell(r, "true_rms_total")] for r in table]
    widths = [max(len(h), *(len(line[i]) for line in lines)) if lines else len(h)
              for i, h in enumerate(head)]
    fmt = "  ".join(f"{{:>{w}}}" for w in widths)
    return "\n".join([fmt.format(*head), *(fmt.format(*line) for line in lines)])


def plot_sweep(table: list[dict], params: Sequence[SweepParam], out_dir: Path) -> list[Path]:
    """For each swept parameter with several values: a PNG of the RMS (measured solid, true
    dashed, mean with its 95 % band) against it, one panel per segment type, one line per
    profile and combination of the other parameters. Returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    names = [p.name for p in params]
    for p in params:
        if len(p.values) < 2:
            continue
        others = [n for n in names if n != p.name]
        lines: dict[tuple, list[dict]] = {}
        for row in table:
            lines.setdefault((row["profile"], *(row[n] for n in others)), []).append(row)
        fig, axes = plt.subplots(1, len(CELL_KEYS), figsize=(4 * len(CELL_KEYS), 3.6),
                                 sharex=True, squeeze=False)
        for ax, cell in zip(axes[0], CELL_KEYS):
            for li, (key, rows) in enumerate(sorted(lines.items())):
                rows = sorted(rows, key=lambda r: _float(r[p.name]))
                x = [_float(r[p.name]) for r in rows]
                color = f"C{li % 10}"
                text = key[0] + "".join(f", {n}={v}" for n, v in zip(others, key[1:]))
                for measure, style in (("rms", "-"), ("true_rms", "--")):
                    base = f"{measure}_{cell}"
                    mean = [r[f"{base}_mean_mm"] for r in rows]
                    ax.plot(x, mean, style, color=color, marker="o", markersize=3,
                            label=f"{text} ({'measured' if measure == 'rms' else 'true'})")
                    ax.fill_between(x, [r[f"{base}_ci95_lo_mm"] for r in rows],
                                    [r[f"{base}_ci95_hi_mm"] for r in rows], color=color,
                                    alpha=0.15, linewidth=0)
            ax.set_title(cell)
            ax.set_xlabel(p.name)
            ax.grid(alpha=0.3)
        axes[0][0].set_ylabel("RMS lateral deviation [mm]")
        axes[0][-1].legend(fontsize=7)
        fig.tight_layout()
        path = Path(out_dir) / f"rms_vs_{p.name.replace('+', '_')}.png"
        atomic_write(path, lambda fh, fig=fig: fig.savefig(fh, format="png", dpi=110))
        plt.close(fig)
        written.append(path)
    return written
