"""What ``dlnet fleet`` runs: its INPUTS (videos, image folders, folders of them, CSV / JSONL manifests) as a list
of :class:`FleetInput` with their sidecar files (K, GPS) and unique output names, all checked before any work starts
(one-line :class:`~dlnet_cli.errors.DlnetError`).

Rules (also in ``dlnet fleet --help`` and docs/fleet.md):

* a folder is one image sequence when it holds images and no video; else a folder of inputs: its videos, its image
  sub-folders (only when it holds no video itself: beside a video they are its frames), and the same rule for its
  sub-folders that hold videos (``drives/*/video.mp4``);
* sidecars (no manifest): ``drive.K.txt`` / ``drive.gps.csv|.gpx|.nmea`` beside ``drive.mp4``, else the ``K.txt`` /
  ``gps.*`` of the video's own folder when it holds one video; an image folder: its own ``K.txt`` / ``gps.*``, else
  ``NAME.K.txt`` / ``NAME.gps.*`` beside it, else its parent's ``K.txt`` / ``gps.*`` when it is the parent's only
  image folder (``dlnet synth``'s ``drive/frames`` + ``drive/K.txt``);
* names: the video's stem (an image folder's name); inputs sharing a stem are named by their parent folders too,
  ``parent_stem``, ``grandparent_parent_stem``, ... until all are distinct; a manifest's ``name`` wins (duplicates
  are an error).
"""

from __future__ import annotations

import csv
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from dlnet_cli.errors import DlnetError
from dlnet_cli.io.images import is_image

VIDEO_EXTENSIONS = (".mp4", ".mov", ".avi", ".mkv", ".m4v", ".webm", ".mpg", ".mpeg", ".ts", ".mts")
GPS_EXTENSIONS = (".csv", ".gpx", ".nmea")
MANIFEST_COLUMNS = ("video", "intrinsics", "gps", "gps_offset", "camera_height", "fov", "name")
_NAME_OK = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]*$")


@dataclass
class FleetInput:
    """One video (or image folder) of the fleet: its sidecars and per-video values (None: the shared option's),
    the output ``name`` (``OUT/name/``) and where it came from (``origin``: a path or ``manifest.csv:ROW``)."""

    video: Path
    name: str = ""
    intrinsics: Path | None = None
    gps: Path | None = None
    gps_offset: float | None = None  # s
    camera_height: float | None = None  # m
    fov: float | None = None  # degrees
    origin: str = ""
    explicit_name: bool = field(default=False, repr=False)


def is_video(path: Path) -> bool:
    """A file with a video suffix (case-insensitive)."""
    return path.is_file() and path.suffix.lower() in VIDEO_EXTENSIONS


def collect_inputs(paths: list[Path]) -> list[FleetInput]:
    """All inputs of ``paths`` (in order, each once), with sidecars and unique names. DlnetError for a missing
    path, a folder with nothing to run, a bad manifest, or two inputs with the same explicit name."""
    if not paths:
        raise DlnetError("no INPUTS: pass videos, image folders, folders of them or a manifest (.csv / .jsonl)")
    items: list[FleetInput] = []
    for p in paths:
        p = Path(p)
        if not p.exists():
            raise DlnetError(f"input {p} does not exist")
        if p.is_file() and p.suffix.lower() in (".csv", ".jsonl"):
            items += read_manifest(p)
        elif p.is_dir():
            found = scan_folder(p)
            if not found:
                raise DlnetError(f"folder {p} holds no videos ({', '.join(VIDEO_EXTENSIONS)}) and no image folders")
            items += [_with_sidecars(f) for f in found]
        elif is_video(p):
            items.append(_with_sidecars(FleetInput(video=p, origin=str(p))))
        else:
            raise DlnetError(f"input {p} is neither a video ({', '.join(VIDEO_EXTENSIONS)}), a folder nor a manifest "
                             "(.csv / .jsonl)")
    items = _unique_inputs(items)
    assign_names(items)
    return items


def _holds_images(folder: Path) -> bool:
    return any(is_image(c) and c.is_file() for c in folder.iterdir())


def _videos(folder: Path) -> list[Path]:
    return sorted(c for c in folder.iterdir() if is_video(c))


def scan_folder(folder: Path, depth: int = 0) -> list[FleetInput]:
    """The inputs of a folder by the rules of the module docstring (image sequences, videos, sub-folders)."""
    try:
        videos = _videos(folder)
        if not videos and _holds_images(folder):
            return [FleetInput(video=folder, origin=str(folder))]
        subs = sorted(c for c in folder.iterdir() if c.is_dir() and not c.name.startswith("."))
    except OSError as exc:
        raise DlnetError(f"cannot read folder {folder}: {exc.strerror or exc}") from None
    found = [FleetInput(video=v, origin=str(v)) for v in videos]
    if depth >= 8:
        return found
    for sub in subs:
        if _videos(sub):
            found += scan_folder(sub, depth + 1)
        elif not videos and _holds_images(sub):
            found.append(FleetInput(video=sub, origin=str(sub)))
        elif not videos:
            found += scan_folder(sub, depth + 1)
    return found


def _first_file(candidates: list[Path]) -> Path | None:
    return next((c for c in candidates if c.is_file()), None)


def _with_sidecars(item: FleetInput) -> FleetInput:
    """``item`` with its K and GPS files found by the sidecar rules (module docstring)."""
    v = item.video
    if v.is_dir():
        own = [v / "K.txt"], [v / f"gps{e}" for e in GPS_EXTENSIONS]
        parent = v.parent
        alone = sum(c.is_dir() and _holds_images(c) for c in parent.iterdir()) == 1
        shared = ([parent / "K.txt"], [parent / f"gps{e}" for e in GPS_EXTENSIONS]) if alone else ([], [])
        beside = [parent / f"{v.name}.K.txt"], [parent / f"{v.name}.gps{e}" for e in GPS_EXTENSIONS]
        k_cands, g_cands = own[0] + beside[0] + shared[0], own[1] + beside[1] + shared[1]
    else:
        beside = [v.with_name(f"{v.stem}.K.txt")], [v.with_name(f"{v.stem}.gps{e}") for e in GPS_EXTENSIONS]
        alone = len(_videos(v.parent)) == 1
        folder = ([v.parent / "K.txt"], [v.parent / f"gps{e}" for e in GPS_EXTENSIONS]) if alone else ([], [])
        k_cands, g_cands = beside[0] + folder[0], beside[1] + folder[1]
    item.intrinsics = item.intrinsics or _first_file(k_cands)
    item.gps = item.gps or _first_file(g_cands)
    return item


def read_manifest(path: Path) -> list[FleetInput]:
    """The rows of a CSV (header with ``video``) or JSONL (one object a line) manifest; paths relative to the
    manifest's folder. DlnetError naming the row for a missing column, file or a bad number."""
    rows = _manifest_rows(path)
    if not rows:
        raise DlnetError(f"manifest {path} lists no videos")
    items = []
    for where, row in rows:
        unknown = sorted(set(row) - set(MANIFEST_COLUMNS))
        if unknown:
            allowed = ", ".join(MANIFEST_COLUMNS)
            raise DlnetError(f"{where}: unknown column(s) {', '.join(unknown)} (allowed: {allowed})")
        items.append(_manifest_item(path.parent, where, row))
    return items


def _manifest_rows(path: Path) -> list[tuple[str, dict]]:
    """``(where, row)`` of every non-empty row: ``where`` is ``manifest.csv:LINE``."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise DlnetError(f"cannot read manifest {path}: {getattr(exc, 'strerror', None) or exc}") from None
    if path.suffix.lower() == ".jsonl":
        rows = []
        for i, line in enumerate(text.splitlines(), 1):
            if not line.strip():
                continue
            try:
                obj = json.loads(line)
            except json.JSONDecodeError as exc:
                raise DlnetError(f"{path}:{i}: not a JSON object ({exc.msg})") from None
            if not isinstance(obj, dict):
                raise DlnetError(f"{path}:{i}: not a JSON object")
            if "video" not in obj:
                raise DlnetError(f"{path}:{i}: no 'video' field (every line needs one)")
            rows.append((f"{path}:{i}", obj))
        return rows
    reader = csv.DictReader(text.splitlines())
    header = [h.strip() for h in (reader.fieldnames or [])]
    if "video" not in header:
        raise DlnetError(f"manifest {path} has no 'video' column (header: {', '.join(header) or 'none'})")
    rows = []
    for i, row in enumerate(reader, 2):
        clean = {k.strip(): (v or "").strip() for k, v in row.items() if k is not None}
        if any(clean.values()):
            rows.append((f"{path}:{i}", {k: v for k, v in clean.items() if v != ""}))
    return rows


def _manifest_item(base: Path, where: str, row: dict) -> FleetInput:
    """One manifest row as a FleetInput (paths resolved against ``base``, numbers checked)."""
    def file(key: str) -> Path | None:
        if row.get(key) in (None, ""):
            return None
        p = Path(str(row[key])).expanduser()
        p = p if p.is_absolute() else base / p
        if not p.exists():
            raise DlnetError(f"{where}: {key} {p} does not exist")
        return p

    def number(key: str, positive: bool) -> float | None:
        if row.get(key) in (None, ""):
            return None
        try:
            x = float(row[key])
        except (TypeError, ValueError):
            raise DlnetError(f"{where}: {key} must be a number, got {row[key]!r}") from None
        if not math.isfinite(x) or (positive and x <= 0):
            raise DlnetError(f"{where}: {key} must be a {'positive ' if positive else ''}number, got {row[key]!r}")
        return x

    video = file("video")
    if video is None:
        raise DlnetError(f"{where}: empty 'video'")
    name = str(row.get("name") or "")
    if name and not _NAME_OK.match(name):
        raise DlnetError(f"{where}: name {name!r} is not a plain folder name (letters, digits, . _ + -)")
    return FleetInput(video=video, name=name, intrinsics=file("intrinsics"), gps=file("gps"),
                      gps_offset=number("gps_offset", False), camera_height=number("camera_height", True),
                      fov=number("fov", True), origin=where, explicit_name=bool(name))


def _unique_inputs(items: list[FleetInput]) -> list[FleetInput]:
    """Each input path once (the first mention wins: a manifest row before a folder scan that finds it again)."""
    seen: set[Path] = set()
    out = []
    for it in items:
        key = it.video.resolve()
        if key in seen and not it.explicit_name:
            continue
        seen.add(key)
        out.append(it)
    return out


def _stem(p: Path) -> str:
    return p.name if p.is_dir() else p.stem


def assign_names(items: list[FleetInput]) -> None:
    """Fill ``name``: explicit names stay (a duplicate is an error); the others are the stem, prefixed by as many
    parent folder names (``parent_stem``) as make every name distinct. Stable: depends only on the paths."""
    explicit: dict[str, str] = {}
    for it in items:
        if it.explicit_name:
            if it.name in explicit:
                raise DlnetError(f"two manifest rows are named {it.name!r} ({explicit[it.name]} and {it.origin}); "
                                 "names must be unique")
            explicit[it.name] = it.origin
    auto = [it for it in items if not it.explicit_name]
    parts = {id(it): [_safe(x) for x in it.video.resolve().parts[1:-1]] for it in auto}
    level = {id(it): 0 for it in auto}
    for _ in range(64):
        for it in auto:
            up = parts[id(it)][len(parts[id(it)]) - level[id(it)]:] if level[id(it)] else []
            it.name = "_".join([*up, _safe(_stem(it.video))])
        groups: dict[str, list[FleetInput]] = {}
        for it in auto:
            groups.setdefault(it.name, []).append(it)
        clashes = [g for n, g in groups.items() if len(g) > 1 or n in explicit]
        if not clashes:
            return
        for g in clashes:
            for it in g:
                level[id(it)] = min(level[id(it)] + 1, len(parts[id(it)]))
    raise DlnetError(f"cannot give distinct names to {', '.join(it.origin for it in auto)}: name them in a manifest")


def _safe(text: str) -> str:
    """A folder-name-safe version of ``text`` (other characters become ``-``)."""
    s = re.sub(r"[^A-Za-z0-9._+-]+", "-", text).strip("-.")
    return s or "input"
