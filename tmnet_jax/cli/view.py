"""`tmnet view` (the 3-D viewer pages of a result folder, opened from disk or served on this machine) and
`tmnet plot` (a run's training curves)."""

from __future__ import annotations

import argparse
from pathlib import Path

from tmnet_jax.cli.common import bounded
from tmnet_jax.errors import TmnetError


def _view(args: argparse.Namespace) -> int:
    from tmnet_jax.pipeline.viewer import result_folders, write_viewers

    out = Path(args.out_dir)
    if not out.is_dir():
        raise TmnetError(f"{out}: not a folder (give the OUT of generate, texture, interpolate or demo)")
    folders = result_folders(out)
    if not folders:
        raise TmnetError(f"{out}: no textured result (no shape.glb in it or below)")
    pages = write_viewers(out, folders)
    start = out / "index.html" if (out / "index.html").is_file() else pages[0]
    print(f"{len(pages)} viewer pages under {out}/; open file://{start.resolve()}")
    if args.serve:
        from tmnet_jax.pipeline.serve import serve_folder

        serve_folder(out, args.port, start.relative_to(out).as_posix())
    return 0


def _plot(args: argparse.Namespace) -> int:
    from tmnet_jax.pipeline.plots import plot_run

    pngs = plot_run(args.workdir, args.out)
    print(f"{len(pngs)} stage figures (PNG and SVG) in {pngs[0].parent}/; index.html shows them")
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "view",
        help="write (or refresh) the 3-D viewer pages of a result folder; --serve shows them over HTTP",
        description=(
            "For every textured result under OUT_DIR (each folder holding a shape.glb: what generate, texture, "
            "interpolate and demo write), write its viewer.html: the shape in an orbiting WebGL viewer with a "
            "turntable, a toggle that colours the parts by name, and its rendered views; the pages work opened "
            "from disk. --serve also serves OUT_DIR on 127.0.0.1 until interrupted (Ctrl-C)."
        ),
    )
    p.add_argument("out_dir", metavar="OUT_DIR", help="a result folder (OUT of generate, texture, interpolate, demo)")
    p.add_argument("--serve", action="store_true", help="serve OUT_DIR over HTTP on 127.0.0.1 until interrupted")
    p.add_argument(
        "--port", type=bounded(int, 0, 65535), default=8000, help="port for --serve (default 8000; 0: any free)"
    )
    p.set_defaults(func=_view)

    p = sub.add_parser(
        "plot",
        help="draw a run's training curves: every stage's logged metrics and its evaluation (PNG and SVG)",
        description=(
            "One figure per stage of RUN (from RUN/<stage>/metrics.jsonl; PartVAE groups as part_vae/<group>): a "
            "panel per logged metric against the step, raw and smoothed, log scale where the values span more than "
            "a factor of 30, and the stage's eval.json numbers. Writes OUT/<stage>.png, .svg and OUT/index.html. "
            "`train all` draws them into RUN/plots/ when it finishes; TensorBoard reads RUN/<stage>/tensorboard/."
        ),
    )
    p.add_argument("workdir", metavar="RUN", help="a run folder (the --workdir of train)")
    p.add_argument("--out", help="output folder (default RUN/plots)")
    p.set_defaults(func=_plot)
