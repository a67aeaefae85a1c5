"""Where several policies leave one task's episodes: the last frame of each episode of several
``film_checkpoint`` contact sheets (same base, task and states, so row i is the same initial state in every
column), side by side under a label each, bordered green where the episode succeeded.

    python -m experiments.film_compare --out docs/figures/collapse_blue_block_on_plate.png \
        base=films/goal_discrete_full_blue_block_on_plate_greedy_sheet.png \
        T2VLA=films/cpu_gf_t2vla_s0_epoch10_blue_block_on_plate_greedy_sheet.png
"""
import argparse

import numpy as np
from PIL import Image, ImageDraw

from experiments.film_checkpoint import MOMENTS


def last_column(sheet: np.ndarray, moments: int = MOMENTS) -> np.ndarray:
    """The last of a sheet's ``moments`` columns (each episode's final frame, with its border)."""
    width = sheet.shape[1] // moments
    return sheet[:, -width:]


def compose(columns: list[tuple[str, np.ndarray]], header: int = 14) -> np.ndarray:
    """Columns side by side, each under its label; columns of unequal height are refused."""
    heights = {c.shape[0] for _, c in columns}
    if len(heights) != 1:
        raise ValueError(f"the sheets film different numbers of episodes or frame sizes (heights {sorted(heights)})")
    body = np.concatenate([c for _, c in columns], axis=1)
    out = Image.new("RGB", (body.shape[1], body.shape[0] + header), "white")
    out.paste(Image.fromarray(body), (0, header))
    draw = ImageDraw.Draw(out)
    x = 0
    for label, c in columns:
        draw.text((x + 3, 1), label, fill="black")
        x += c.shape[1]
    return np.asarray(out)


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m experiments.film_compare", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("sheets", nargs="+", metavar="LABEL=SHEET_PNG")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    columns = []
    for item in args.sheets:
        label, sep, path = item.partition("=")
        if not sep or not label:
            raise SystemExit(f"each sheet is LABEL=PATH, got {item!r}")
        columns.append((label, last_column(np.asarray(Image.open(path).convert("RGB")))))
    try:
        Image.fromarray(compose(columns)).save(args.out)
    except ValueError as e:
        raise SystemExit(str(e))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
