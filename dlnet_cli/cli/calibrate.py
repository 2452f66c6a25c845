"""`dlnet calibrate`: camera intrinsics from chessboard photos (OpenCV)."""

from __future__ import annotations

import glob
from pathlib import Path

import typer

from dlnet_cli.errors import DlnetError

HELP = "Calibrate a camera from chessboard photos: writes K and distortion to an intrinsics file."


def _expand(inputs: list[str]) -> list[Path]:
    """Files as given; folders -> their image files (sorted); unexpanded globs (``*.jpg``) are expanded."""
    from dlnet_cli.io.images import IMAGE_EXTENSIONS, list_images

    paths: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            found = list_images(p)
            if not found:
                raise DlnetError(f"folder {p} holds no images ({', '.join(IMAGE_EXTENSIONS)})")
            paths += found
        elif not p.exists() and glob.has_magic(item):
            matches = sorted(Path(m) for m in glob.glob(item))
            if not matches:
                raise DlnetError(f"no files match {item}")
            paths += matches
        else:
            paths.append(p)
    return paths


def command(
    images: list[str] | None = typer.Argument(
        None,
        metavar="IMAGES...",
        help="Chessboard photos (files, folders of images, or glob patterns), all from the same camera.",
    ),
    pattern: str = typer.Option(
        "9x6", "--pattern", "-p", help="Inner corners of the chessboard, per row x per column (e.g. 9x6)."
    ),
    square: float = typer.Option(
        0.025, "--square", help="Side of one chessboard square in meters (does not change K)."
    ),
    output: Path = typer.Option(
        Path("K.txt"), "--output", "-o", help="Intrinsics file to write (3x3 K, then a line 'dist k1 k2 p1 p2 k3')."
    ),
) -> None:
    """Calibrate a camera from photos of a chessboard.

    Finds the board's inner corners in every photo (cv2.findChessboardCorners + cornerSubPix), then estimates K and
    the distortion coefficients (cv2.calibrateCamera). Photos without a board, or of a different size than the
    others, are rejected and listed. Prints the RMS reprojection error and writes the intrinsics file that
    `dlnet depth/reconstruct --intrinsics` read.
    """
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
    from rich.table import Table

    from dlnet_cli.io.calibration import calibrate_chessboard, parse_pattern
    from dlnet_cli.io.intrinsics import write_intrinsics

    cols, rows = parse_pattern(pattern)
    paths = _expand(list(images or []))
    if not paths:
        raise DlnetError("no calibration images given (pass chessboard photos, e.g. `dlnet calibrate cal/*.jpg`)")
    if output.exists() and output.is_dir():
        raise DlnetError(f"output {output} is a folder; give a file name such as {output / 'K.txt'}")

    console = Console()
    with Progress(
        TextColumn("[bold]finding corners"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
        transient=True,
    ) as progress:
        task = progress.add_task("corners", total=len(paths))
        result = calibrate_chessboard(paths, (cols, rows), square=square, on_image=lambda _p: progress.advance(task))

    table = Table(title=f"{cols}x{rows} chessboard", show_lines=False)
    table.add_column("image")
    table.add_column("status")
    table.add_column("RMS px / reason")
    for p, err in result.used:
        table.add_row(p.name, "[green]used", f"{err:.3f}")
    for p, reason in result.rejected:
        table.add_row(p.name, "[red]rejected", reason)
    console.print(table)

    intr = result.intrinsics
    write_intrinsics(output, intr)
    w, h = result.image_size
    console.print(f"used [bold]{len(result.used)}[/] of {len(paths)} images ({w}x{h}), rejected {len(result.rejected)}")
    console.print(f"RMS reprojection error: [bold]{result.rms:.3f}[/] px")
    console.print(f"fx={intr.fx:.2f} fy={intr.fy:.2f} cx={intr.cx:.2f} cy={intr.cy:.2f}")
    console.print("dist (k1 k2 p1 p2 k3): " + " ".join(f"{d:.5f}" for d in intr.dist or ()))
    if result.rms > 1.5:
        console.print("[yellow]warning: RMS error above 1.5 px; check the photos and --pattern[/]")
    console.print(f"wrote {output}")
