"""`dlnet export colmap` and `dlnet export nerfstudio`: a `reconstruct --save-frames` run for other tools."""

from __future__ import annotations

from pathlib import Path

import typer

HELP = "Export a `reconstruct --save-frames` run: a COLMAP text model, a nerfstudio dataset."

app = typer.Typer(no_args_is_help=True, help=HELP, rich_markup_mode="rich")

RUN_HELP = "Run folder of `dlnet reconstruct --save-frames`."
OUT_HELP = "Output folder (written whole: a temporary folder beside it, then renamed)."
FORCE_HELP = "Replace OUT_DIR when it exists and is not empty."


def _report(what: str, summary: dict) -> None:
    from dlnet_cli.cli._common import print_warnings

    print_warnings(summary["warnings"])
    typer.echo(f"{what} in {summary['out']} ({summary['units']})")


@app.command("colmap", short_help="COLMAP text model (cameras, images, points3D with tracks) + images/.")
def colmap(
    run_dir: Path = typer.Argument(..., help=RUN_HELP, show_default=False),
    out_dir: Path = typer.Argument(..., help=OUT_HELP, show_default=False),
    step: int = typer.Option(8, "--step", min=1, help="Sample every STEP-th depth pixel (each axis) as a 3D point."),
    neighbors: int = typer.Option(5, "--neighbors", min=0, help="Saved frames each side searched for a point's "
                                  "observations."),
    depth_tol: float = typer.Option(0.02, "--depth-tol", help="Relative depth agreement of an observation."),
    force: bool = typer.Option(False, "--force", help=FORCE_HELP),
) -> None:
    """COLMAP text model of a run: cameras.txt (PINHOLE at the saved frames' resolution), images.txt (world-to-camera
    poses, 2D observations), points3D.txt (back-projected pixels with their tracks) and images/.

    Example: [bold]dlnet export colmap recon colmap && colmap gui --import_path colmap --image_path colmap/images[/]
    """
    from dlnet_cli.reconstruct.export_colmap import ColmapOptions, export_colmap

    s = export_colmap(run_dir, out_dir, ColmapOptions(step=step, neighbors=neighbors, depth_tol=depth_tol), force)
    _report(f"{s['images']} images, {s['points']} points, {s['observations']} observations "
            f"(mean track {s['mean_track_length']:.1f})", s)


@app.command("nerfstudio", short_help="nerfstudio dataset: transforms.json (OpenGL cameras), images/, sparse_pc.ply.")
def nerfstudio(
    run_dir: Path = typer.Argument(..., help=RUN_HELP, show_default=False),
    out_dir: Path = typer.Argument(..., help=OUT_HELP, show_default=False),
    force: bool = typer.Option(False, "--force", help=FORCE_HELP),
) -> None:
    """nerfstudio dataset of a run: transforms.json (intrinsics, per-frame file_path and camera-to-world
    transform_matrix in the OpenGL convention), images/ and sparse_pc.ply (the fused cloud).

    Example: [bold]dlnet export nerfstudio recon ns && ns-train splatfacto --data ns[/]
    """
    from dlnet_cli.reconstruct.export_nerfstudio import export_nerfstudio

    s = export_nerfstudio(run_dir, out_dir, force)
    _report(f"{s['images']} images{' + sparse_pc.ply' if s['points'] else ''}", s)
