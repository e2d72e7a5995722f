"""The README's figures (docs/results/*.png), copied small from a finished `reproduce` folder.

`make figures` runs `write_readme_figures("results")`: every `docs/results/<name>.png` the README
links is looked up among the figures of the stages that results.json describes, downscaled and
palette-quantized to at most MAX_BYTES, and written atomically. A README figure the run did not
produce is reported, and nothing is written for it.
"""
from __future__ import annotations

import io
import re
from pathlib import Path

from ...utils.io import atomic_write_bytes, read_json

MAX_BYTES = 150 * 1024  # a figure in the repository stays below this
WIDTHS = (1400, 1200, 1000, 850, 700, 560)  # [px] tried in turn until the PNG is small enough
_LINK = re.compile(r"docs/results/([\w.+-]+\.png)")


def readme_figure_names(readme: str | Path) -> list[str]:
    """File names of the docs/results/*.png figures the README links, in order, once each."""
    return list(dict.fromkeys(_LINK.findall(Path(readme).read_text())))


def stage_folders(results: str | Path) -> list[Path]:
    """The stage folders of the finished run in `results` (the ones its results.json settings name)."""
    from ..pipeline import RunContext, load_stages
    from ..reproduce import stages

    results = Path(results)
    doc = read_json(results / "results.json", "the results of `usv-nmpc reproduce`")
    ctx = RunContext(out=results, quick=bool(doc.get("quick")), options=dict(doc.get("options") or {}))
    all_stages = stages()
    done = load_stages(ctx, all_stages)
    return [ctx.stage_dir(s.name) for s in all_stages if s.name in done]


def small_png(data: bytes, max_bytes: int = MAX_BYTES) -> bytes:
    """The PNG `data`, or if larger than max_bytes, re-encoded with a 256-colour palette and
    narrowed until it fits."""
    from PIL import Image

    if len(data) <= max_bytes:  # already small: the figure as `reproduce` drew it
        return data
    img = Image.open(io.BytesIO(data)).convert("RGB")
    out = b""
    for width in WIDTHS:
        im = img if img.width <= width else img.resize((width, round(img.height * width / img.width)),
                                                        Image.Resampling.LANCZOS)
        buf = io.BytesIO()
        im.quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE).save(
            buf, format="PNG", optimize=True)
        out = buf.getvalue()
        if len(out) <= max_bytes:
            return out
    raise ValueError(f"cannot bring the figure below {max_bytes // 1024} KiB (smallest {len(out) // 1024} KiB)")


def write_readme_figures(results: str | Path, readme: str | Path = "README.md",
                         out_dir: str | Path = "docs/results") -> tuple[list[Path], list[str]]:
    """Write the README's figures from `results`; returns (written files, names not found)."""
    folders = stage_folders(results)
    written, missing = [], []
    for name in readme_figure_names(readme):
        found = [f / name for f in folders if (f / name).is_file()]
        if not found:
            missing.append(name)
            continue
        written.append(atomic_write_bytes(Path(out_dir) / name, small_png(found[0].read_bytes())))
    return written, missing


def main(results: str = "results", readme: str = "README.md", out_dir: str = "docs/results") -> int:
    """`make figures`: print what was written; exit 1 if a README figure is missing from the run."""
    import sys

    if not (Path(results) / "results.json").is_file():
        print(f"figures: {results}/results.json not found; run `make run` (or `usv-nmpc reproduce --out "
              f"{results}`) first", file=sys.stderr)
        return 1
    written, missing = write_readme_figures(results, readme, out_dir)
    for p in written:
        print(f"{p} ({p.stat().st_size // 1024} KiB)")
    if missing:
        print(f"figures: {results} has no {', '.join(missing)} (is the run finished, and not --quick?)",
              file=sys.stderr)
        return 1
    return 0
