"""The figures of `granular-bif branches`, drawn from a `forms.branches.BranchesResult`.

Each figure marks only its own branch's points: the homogeneous branch's branch points on its
diagram, spectrum and modes; the folds (and branch points) of a switched branch on that branch.
The two halves of a pitchfork that are mirror images of each other (the same f, p curve) are
drawn once and labelled as a pair, so that the legend lists only lines that can be seen.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from forms.branches import BranchesResult, SwitchedBranchResult

__all__ = ["figures", "mirror_groups", "branch_diagram", "eigenvalues", "modes", "profiles"]

# two switched branches are one curve on the diagram when every point of each lies within this
# fraction of the axes' span of a point of the other
SAME_CURVE = 1e-3


def figures(result: BranchesResult, preset: str | None = None) -> dict:
    """The figure writers by file name (branches.png, eigenvalues.png, modes.png, profiles.png where
    there is something to show), as `bifurcation.cli.Report` takes them; `preset` names the
    parameter set in the titles."""
    def writer(draw, dpi):
        return lambda path: draw(result, preset).savefig(Path(path), format="png", dpi=dpi)

    written = {"branches.png": writer(branch_diagram, 120), "eigenvalues.png": writer(eigenvalues, 120)}
    if result.branch_points:
        written["modes.png"] = writer(modes, 110)
    if any(b.profiles for b in result.followed):
        written["profiles.png"] = writer(profiles, 110)
    return written


def _axis(result: BranchesResult) -> tuple[str, str, str]:
    """The continued parameter's name (the key of its values), its axis label and its symbol in titles."""
    if result.settings.param == "gamma":
        return "gamma", r"$\Gamma$", r"$\Gamma$"
    return "f", r"filling fraction $f$", "f"


def mirror_groups(result: BranchesResult) -> list[list[int]]:
    """The followed switched branches (indices into result.followed) grouped by curve: a pair of
    halves from the same branch point and kernel direction, of opposite signs, whose f, p curves
    coincide, is one group; every other branch is a group of its own."""
    followed = result.followed
    span = _span(result)
    groups, taken = [], set()
    for i, a in enumerate(followed):
        if i in taken:
            continue
        group = [i]
        for j in range(i + 1, len(followed)):
            if j not in taken and _mirror(a.record, followed[j].record, span):
                group.append(j)
                taken.add(j)
                break
        groups.append(group)
    return groups


def _span(result: BranchesResult) -> tuple[float, float]:
    name = _axis(result)[0]
    f = [getattr(p, name) for p in result.homogeneous] + [x for b in result.followed for x in b.record[name]]
    p = [q.p for q in result.homogeneous] + [x for b in result.followed for x in b.record["p"]]
    return (np.ptp(f) or 1.0), (np.ptp(p) or 1.0)


def _mirror(a: dict, b: dict, span: tuple[float, float]) -> bool:
    if (a["from_branch_point"], a["direction"]) != (b["from_branch_point"], b["direction"]) or a["sign"] == b["sign"]:
        return False
    name = "gamma" if "gamma" in a else "f"
    pa = np.column_stack([np.asarray(a[name]) / span[0], np.asarray(a["p"]) / span[1]])
    pb = np.column_stack([np.asarray(b[name]) / span[0], np.asarray(b["p"]) / span[1]])
    return _off_curve(pa, pb) <= SAME_CURVE and _off_curve(pb, pa) <= SAME_CURVE


def _off_curve(points: np.ndarray, curve: np.ndarray) -> float:
    """The largest distance of `points` from the polyline `curve` (the halves' steps need not match)."""
    if len(curve) == 1:
        return float(np.linalg.norm(points - curve[0], axis=1).max())
    start, d = curve[:-1], np.diff(curve, axis=0)
    length2 = np.maximum((d * d).sum(axis=1), 1e-300)
    t = np.clip(((points[:, None, :] - start[None]) * d[None]).sum(axis=2) / length2, 0.0, 1.0)
    nearest = start[None] + t[..., None] * d[None]
    return float(np.linalg.norm(nearest - points[:, None, :], axis=2).min(axis=1).max())


def _label(result: BranchesResult, group: list[int]) -> str:
    """'branch 0 (from branch point 0, sign +1)' or 'branches 0 & 1 (from branch point 0, signs +1 & -1:
    mirror images)'."""
    records = [result.followed[i].record for i in group]
    start = records[0]["from_branch_point"]
    if len(group) == 1:
        return f"branch {group[0]} (from branch point {start}, sign {records[0]['sign']:+d})"
    signs = " & ".join(f"{r['sign']:+d}" for r in records)
    return f"branches {' & '.join(map(str, group))} (mirror images: from branch point {start}, signs {signs})"


def _stability_styled(axes, f, p, n_unstable, color: str, label: str) -> None:
    """One branch: stable stretches solid, unstable dashed, each drawn over the segments whose two
    ends share the property (the convention of bifurcation diagrams); a legend entry per style drawn."""
    f, p = np.asarray(f, dtype=float), np.asarray(p, dtype=float)
    unstable = np.array([count is None or count > 0 for count in n_unstable])
    for flag, style, which in ((False, "-", "stable"), (True, "--", "unstable")):
        keep = np.where(unstable[:-1] == flag, 1.0, np.nan)
        xs = np.column_stack([f[:-1], f[1:], np.full(len(f) - 1, np.nan)]).ravel()
        ys = np.column_stack([p[:-1] * keep, p[1:] * keep, np.full(len(f) - 1, np.nan)]).ravel()
        if np.isfinite(ys).any():
            axes.plot(xs, ys, color=color, ls=style, lw=1.4, label=f"{label}, {which}")


def _title(result: BranchesResult, preset: str | None) -> str:
    d = result.domain
    named = f"{preset}, " if preset else ""
    fixed = f"f = {result.settings.f:g}" if result.settings.param == "gamma" else f"$\\Gamma$ = {result.params.gamma:g}"
    return f"{named}{fixed}, {d.shape} L = {d.length:g}, {d.cells} cells P{d.degree}"


def branch_diagram(result: BranchesResult, preset: str | None = None):
    """p against f: the homogeneous branch with its branch points, each switched branch (a mirror pair
    once) with its own folds and branch points in its colour, the area rule's P*."""
    from matplotlib.figure import Figure

    figure = Figure(figsize=(6.8, 6.2), layout="constrained")
    # the legend below the diagram, in axes of its own: the branches fill every corner of the plot
    axes, legend = figure.subplots(2, 1, height_ratios=(3.0, 1.0))
    h = result.homogeneous
    name, label_x, _ = _axis(result)
    _stability_styled(axes, [getattr(p, name) for p in h], [p.p for p in h], [p.n_unstable for p in h], "C0",
                      "homogeneous")
    if result.branch_points:
        axes.plot([getattr(b, name) for b in result.branch_points], [b.p for b in result.branch_points], "o",
                  color="C3", ms=5,
                  label="branch points of the homogeneous branch")
    secondary_labelled = False
    for colour, group in enumerate(mirror_groups(result), start=1):
        record = result.followed[group[0]].record
        label = _label(result, group)
        color = f"C{colour if colour < 3 else colour + 1}"  # C3 marks the homogeneous branch points
        _stability_styled(axes, record[name], record["p"], record["n_unstable"], color, label)
        folds = [fold for fold in result.folds if fold.branch == group[0]]
        if folds:
            axes.plot([getattr(fold, name) for fold in folds], [fold.p for fold in folds], "^", color=color, mec="k", ms=7,
                      label=f"fold{'s' if len(folds) > 1 else ''} of {label.split(' (')[0]}")
        secondary = [c for c in record["stability_changes"] if c["kind"] != "fold"]
        if secondary:
            axes.plot([c[name] for c in secondary], [c["p"] for c in secondary], "o", mfc="none", color=color, ms=6,
                      label=None if secondary_labelled else "branch points of switched branches")
            secondary_labelled = True
    if result.binodal and result.followed:
        if name == "gamma":  # P* depends on Gamma: the bulk coexistence whose gas is at this f, a point
            axes.plot([result.binodal["gamma"]], [result.binodal["P"]], "x", color="0.3", ms=8,
                      label=f"area rule: gas at f, $\\Gamma$ = {result.binodal['gamma']:.6g}")
        else:
            axes.axhline(result.binodal["P"], color="0.4", lw=0.8, ls=":", label=f"area rule P* = {result.binodal['P']:.6g}")
    axes.set_xlabel(label_x)
    axes.set_ylabel(r"pressure $p$")
    axes.set_title(_title(result, preset), fontsize=10)
    legend.set_axis_off()
    legend.legend(*axes.get_legend_handles_labels(), loc="center", fontsize=7, frameon=False)
    return figure


def eigenvalues(result: BranchesResult, preset: str | None = None):
    """The eigenvalues nearest zero against the continued parameter along the homogeneous branch, its
    branch points as vertical lines."""
    from matplotlib.figure import Figure

    figure = Figure(figsize=(6.4, 4.4), layout="constrained")
    axes = figure.subplots()
    name, label_x, _ = _axis(result)
    f = np.concatenate([[getattr(p, name)] * len(p.eigenvalues) for p in result.homogeneous])
    values = np.concatenate([p.eigenvalues for p in result.homogeneous])
    axes.plot(f, values, ".", color="C0", ms=3, label="eigenvalues nearest 0")
    axes.axhline(0.0, color="k", lw=0.6)
    for i, b in enumerate(result.branch_points):
        axes.axvline(getattr(b, name), color="C3", lw=0.6, ls=":", label="branch points" if i == 0 else None)
    axes.set_xlabel(label_x)
    axes.set_ylabel(r"growth rate $\lambda$")
    axes.set_title(f"spectrum along the homogeneous branch (> 0: unstable)\n{_title(result, preset)}", fontsize=9)
    axes.legend(fontsize=7)
    return figure


def _is_line(x: np.ndarray) -> bool:
    """Dof coordinates of a 1D mesh (one column, or a second one that is constant)."""
    return x.shape[1] == 1 or np.ptp(x[:, 1]) == 0


def modes(result: BranchesResult, preset: str | None = None):
    """The critical modes of the first six branch points of the homogeneous branch, a row each."""
    from matplotlib.figure import Figure

    shown = result.branch_points[:6]
    columns = max(len(b.modes) for b in shown)
    figure = Figure(figsize=(3.2 * columns + 0.4, 2.4 * len(shown)), layout="constrained")
    grid = figure.subplots(len(shown), columns, squeeze=False)
    for row, b in enumerate(shown):
        for column in range(columns):
            axes = grid[row][column]
            if column >= len(b.modes):
                axes.set_axis_off()
                continue
            x, values = b.modes[column]
            if _is_line(x):
                order = np.argsort(x[:, 0])
                axes.plot(x[order, 0], values[order], "C0-")
                axes.set_xlabel("x")
            else:
                axes.tripcolor(x[:, 0], x[:, 1], values, shading="gouraud", cmap="RdBu_r")
                axes.set_aspect("equal")
            name, _, symbol = _axis(result)
            axes.set_title(f"{b.index}: {symbol} = {getattr(b, name):.6f}, {b.mode}, k = {b.k_modes[column]:.4g}",
                           fontsize=8)
    figure.suptitle(f"critical modes at the branch points\nof the homogeneous branch\n{_title(result, preset)}", fontsize=8)
    return figure


def profiles(result: BranchesResult, preset: str | None = None):
    """The states along the switched branches (a mirror pair once), as log10(zeta - 1), where the
    cluster is the small values, and as the local filling fraction 1/zeta, what experiments image.
    1D: two panels per branch, a curve per point shown; 2D: a row of snapshots of each (a half-disk
    drawn with its mirror image: the whole disk's symmetric state)."""
    from matplotlib.figure import Figure

    # a member of a pair may have no profiles (a branch resumed from its checkpoint after it ended
    # keeps no states): the pair is shown by the member that has them
    shown = [(group, next(i for i in group if result.followed[i].profiles)) for group in mirror_groups(result)
             if any(result.followed[i].profiles for i in group)]
    groups = [group for group, _ in shown]
    branches = [result.followed[i] for _, i in shown]
    line = all(_is_line(x) for b in branches for _, x, _ in b.profiles)
    if line:
        figure = Figure(figsize=(10.0, 2.9 * len(groups)), layout="constrained")
        grid = figure.subplots(len(groups), 2, squeeze=False)
    else:
        columns = max(len(b.profiles) for b in branches)
        figure = Figure(figsize=(3.3 * columns, 2.9 * 2 * len(groups)), layout="constrained")
        grid = figure.subplots(2 * len(groups), columns, squeeze=False)
    mirrored = result.domain.shape == "half-disk"
    for row, ((group, index), branch) in enumerate(zip(shown, branches)):
        title = _label(result, group) + (f"; shown: branch {index}" if len(group) > 1 else "")
        if line:
            _profile_lines(grid[row], branch, title, result.binodal, _axis(result)[2])
        else:
            _profile_maps(figure, grid[2 * row], grid[2 * row + 1], branch, title, mirrored, _axis(result)[2])
    figure.suptitle(f"phase-separated states along the switched branches; {_title(result, preset)}", fontsize=9)
    return figure


def _profile_lines(pair, branch: SwitchedBranchResult, title: str, binodal: dict | None, symbol: str = "f") -> None:
    left, right = pair
    for i, (f, x, eps) in enumerate(branch.profiles):
        order = np.argsort(x[:, 0])
        left.semilogy(x[order, 0], eps[order], color=f"C{i % 10}", lw=1, label=f"{symbol} = {f:.4f}")
        right.plot(x[order, 0], 1.0 / (1.0 + eps[order]), color=f"C{i % 10}", lw=1)
    if binodal:
        right.axhline(binodal["f_gas"], color="0.4", lw=0.8, ls=":", label=f"area rule's gas f = {binodal['f_gas']:.4g}")
        right.legend(fontsize=6, loc="lower left")
    left.set(xlabel="x", ylabel=r"$\zeta - 1$ (cluster: small)")
    right.set(xlabel="x", ylabel=r"local filling fraction $1/\zeta$", ylim=(0.0, 1.02))
    left.set_title(title, fontsize=8, loc="left")
    left.legend(fontsize=6, ncol=2)


def _profile_maps(figure, top, bottom, branch: SwitchedBranchResult, title: str, mirrored: bool,
                  symbol: str = "f") -> None:
    for column, (upper, lower) in enumerate(zip(top, bottom)):
        if column >= len(branch.profiles):
            upper.set_axis_off()
            lower.set_axis_off()
            continue
        f, x, eps = branch.profiles[column]
        X, Y = x[:, 0], x[:, 1]
        fields = (np.log10(eps), 1.0 / (1.0 + eps))
        if mirrored:
            X, Y = np.concatenate([X, X]), np.concatenate([Y, -Y])
            fields = tuple(np.concatenate([v, v]) for v in fields)
        for axes, values, label, limits in ((upper, fields[0], r"$\log_{10}(\zeta - 1)$", (None, None)),
                                            (lower, fields[1], r"$1/\zeta$", (0.0, 1.0))):
            image = axes.tripcolor(X, Y, values, shading="gouraud", cmap="viridis", vmin=limits[0], vmax=limits[1])
            figure.colorbar(image, ax=axes, label=label, shrink=0.8)
            axes.set_aspect("equal")
            axes.set_title(f"{symbol} = {f:.4f}", fontsize=8)
        if column == 0:
            upper.set_title("")
            upper.set_title(f"{title}\n{symbol} = {f:.4f}", fontsize=7, loc="left")
