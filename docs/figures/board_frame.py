"""Draw the chessboard's base frame as ``detect --chessboard`` defines it (the picture in
docs/calibrate-your-robot.md).

    python docs/figures/board_frame.py -o docs/figures/board_frame.png

A board of COLS x ROWS inner corners (10 x 7, the bundled data set's) seen from its printed
side: P1 at the origin, P2 along +x, P(COLS+1) along +y, z into the board; the square
between P1, P2, P(COLS+1) and P(COLS+2) has the ``--first-square`` colour (black here). The
board's corner points come from :class:`mirror_factors.frontend.targets.ChessboardTarget`,
so the picture follows the code's definition.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from mirror_factors.frontend.targets import ChessboardTarget  # noqa: E402


def draw(cols: int, rows: int, path: Path) -> None:
    target = ChessboardTarget(cols, rows, 1.0, "black")
    pts = target.points()
    ids = target.ids
    fig, ax = plt.subplots(figsize=(7.6, 5.6))
    # squares: (cols + 1) x (rows + 1); the one at (i, j) spans [i - 1, i] x [j - 1, j] in
    # corner units, so square (1, 1) is the one between P1, P2, P(cols+1), P(cols+2)
    for j in range(rows + 1):
        for i in range(cols + 1):
            black = (i + j) % 2 == 0  # square (1, 1) black, as --first-square black says
            ax.add_patch(Rectangle((i - 1, j - 1), 1, 1, facecolor="0.15" if black else "white",
                                   edgecolor="0.6", linewidth=0.5))
    ax.plot(pts[:, 0], pts[:, 1], "o", color="tab:orange", markersize=3)
    # label offsets (points) chosen to leave the first square visible
    label = {0: (-30, 10), 1: (5, 5), cols - 1: (5, 5), cols: (-34, -4),
             len(ids) - 1: (5, -16)}
    for k, offset in label.items():
        x, y = pts[k, 0], pts[k, 1]
        ax.annotate(ids[k], (x, y), xytext=offset, textcoords="offset points",
                    color="tab:orange", fontsize=11, fontweight="bold",
                    bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none",
                          "alpha": 0.85})
    ax.add_patch(Rectangle((0, 0), 1, 1, fill=False, edgecolor="tab:orange", linewidth=2.5,
                           linestyle="--"))
    ax.annotate("first square (black)", (1.0, 0.9), xytext=(1.6, 1.6), color="tab:orange",
                fontsize=10, fontweight="bold", arrowprops={"arrowstyle": "->",
                                                            "color": "tab:orange"},
                bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "none"})
    arrow = {"arrowstyle": "-|>", "color": "tab:red", "lw": 2.5, "mutation_scale": 18}
    ax.annotate("", xy=(2.6, 0), xytext=(0, 0), arrowprops=arrow)
    ax.annotate("", xy=(0, 2.6), xytext=(0, 0), arrowprops=arrow)
    ax.text(2.7, 0.05, "x", color="tab:red", fontsize=15, fontweight="bold", va="center")
    ax.text(0.08, 2.85, "y", color="tab:red", fontsize=15, fontweight="bold", ha="left")
    ax.plot(0, 0, "o", markersize=16, markerfacecolor="white", markeredgecolor="tab:red",
            markeredgewidth=2)
    ax.plot(0, 0, "x", markersize=10, color="tab:red", markeredgewidth=2)
    ax.text(-0.2, -1.15, "z: into the board", color="tab:red", fontsize=10, ha="right",
            va="bottom")
    ax.set_xlim(-3.0, cols + 0.8)
    ax.set_ylim(rows + 0.9, -1.6)  # y down, as the board is seen from its printed side
    ax.set_aspect("equal")
    ax.axis("off")
    ax.set_title(f"--chessboard {cols}x{rows} --first-square black, seen from the printed "
                 "side\n(the camera's mirror image sees this side; units: --square)",
                 fontsize=10)
    ax.text(cols / 2 - 0.5, rows + 0.75,
            f"{cols} inner corners per row (P1..P{cols}), {rows} rows.\nTurned by 180 deg, "
            f"P{cols * rows} takes P1's place and its first square is white: the colour tells "
            "the two apart",
            ha="center", fontsize=8.5, color="0.25")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("-o", "--output", type=Path, required=True, help="the PNG to write")
    parser.add_argument("--cols", type=int, default=10, help="inner corners per row")
    parser.add_argument("--rows", type=int, default=7, help="rows of inner corners")
    args = parser.parse_args(argv)
    draw(args.cols, args.rows, args.output)
    print(f"written: {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
