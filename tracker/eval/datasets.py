"""Readers for tracking benchmarks on disk: OTB-style folders, UAV123@10fps, DTB70 and UAVTrack112.

Each reader returns `Sequence`s (frame paths, ground truth, attributes). A layout that does not match raises
`DatasetError` naming the offending file (and line, for annotation files).
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tracker.corpus import cached_corpus, is_corpus
from tracker.types import DatasetError, TrackerError

logger = logging.getLogger(__name__)

IMAGE_EXTS = (".jpg", ".jpeg", ".png", ".bmp")
FORMATS = ("auto", "otb", "corpus", "uav123", "dtb70", "uavtrack112")

# Attribute names in the order of the flags in each benchmark's per-sequence attribute file.
UAV123_ATTRIBUTES = ("SV", "ARC", "LR", "FM", "FOC", "POC", "OV", "BC", "IV", "VC", "CM", "SOB")
DTB70_ATTRIBUTES = ("SV", "ARV", "OCC", "DEF", "FCM", "IPR", "OPR", "OV", "BC", "SOA", "MB")
UAVTRACK112_ATTRIBUTES = ("ARC", "BC", "CM", "FM", "FOC", "IV", "LR", "OV", "POC", "SOB", "SV", "VC", "MB")




@dataclass(frozen=True)
class Sequence:
    """One evaluation sequence: frame files in order, one GT box (x,y,w,h; NaN = target absent) per frame."""

    name: str
    frames: tuple[Path, ...]
    gt: np.ndarray = field(repr=False)  # (N, 4) float64
    attributes: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def init_box(self) -> tuple[float, float, float, float]:
        return tuple(float(v) for v in self.gt[0])  # type: ignore[return-value]


def read_groundtruth(path: Path) -> np.ndarray:
    """Read an `x,y,w,h` per line file (comma, tab or space separated; `NaN` allowed) into an (N, 4) array."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"ground-truth file missing: {path}")
    rows: list[list[float]] = []
    with path.open("r", encoding="utf-8", errors="replace") as fh:
        for lineno, raw in enumerate(fh, start=1):
            line = raw.strip()
            if not line:
                continue
            parts = [p for p in re.split(r"[,\s;]+", line) if p]
            if len(parts) != 4:
                raise DatasetError(f"{path}:{lineno}: expected 4 values x,y,w,h, got {len(parts)}: {line!r}")
            try:
                values = [float(p) for p in parts]
            except ValueError:
                raise DatasetError(f"{path}:{lineno}: not a number in {line!r}") from None
            if any(math.isinf(v) for v in values):
                raise DatasetError(f"{path}:{lineno}: infinite value in {line!r}")
            rows.append(values)
    if not rows:
        raise DatasetError(f"{path}: no ground-truth lines")
    return np.asarray(rows, dtype=np.float64)


def read_attributes(path: Path, names: tuple[str, ...]) -> tuple[str, ...]:
    """Read a one-line 0/1 flag file (comma or space separated) and return the names of the set flags."""
    text = Path(path).read_text(encoding="utf-8", errors="replace").strip()
    parts = [p for p in re.split(r"[,\s]+", text) if p]
    if len(parts) != len(names):
        raise DatasetError(
            f"{path}:1: expected {len(names)} attribute flags ({','.join(names)}), got {len(parts)}"
        )
    flags = []
    for p in parts:
        try:
            flags.append(int(float(p)))
        except ValueError:
            raise DatasetError(f"{path}:1: attribute flag {p!r} is not 0 or 1") from None
    return tuple(n for n, f in zip(names, flags) if f)


def _images(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTS and p.is_file())


def _check_lengths(name: str, frames: list[Path], gt: np.ndarray, gt_path: Path) -> None:
    if not frames:
        raise DatasetError(f"sequence {name}: no images found for {gt_path}")
    if len(frames) != len(gt):
        raise DatasetError(
            f"{gt_path}: {len(gt)} ground-truth lines but {len(frames)} frames for sequence {name}"
        )


# --- OTB-style folder (also DTB70): <root>/<seq>/img/*.jpg + groundtruth_rect.txt --------------------------


def _find_attr_file(seq_dir: Path, extra: list[Path]) -> Path | None:
    for cand in [*sorted(seq_dir.glob("attributes*.txt")), *extra]:
        if cand.is_file():
            return cand
    return None


def _read_otb_like(root: Path, attr_names: tuple[str, ...] | None, attr_dirs: list[Path]) -> list[Sequence]:
    seqs = []
    for seq_dir in sorted(p for p in root.iterdir() if p.is_dir()):
        gt_path = seq_dir / "groundtruth_rect.txt"
        img_dir = seq_dir / "img"
        if not gt_path.is_file() and not img_dir.is_dir():
            continue  # not a sequence folder (e.g. an `att/` folder)
        if not gt_path.is_file():
            raise DatasetError(f"ground-truth file missing: {gt_path}")
        if not img_dir.is_dir():
            raise DatasetError(f"image folder missing: {img_dir} (expected {seq_dir.name}/img/*.jpg)")
        gt = read_groundtruth(gt_path)
        frames = _images(img_dir)
        _check_lengths(seq_dir.name, frames, gt, gt_path)
        attrs: tuple[str, ...] = ()
        attr_file = _find_attr_file(seq_dir, [d / f"{seq_dir.name}.txt" for d in attr_dirs])
        if attr_file is not None and attr_names is not None:
            attrs = read_attributes(attr_file, attr_names)
        seqs.append(Sequence(seq_dir.name, tuple(frames), gt, attrs))
    if not seqs:
        raise DatasetError(f"{root}: no sequences (expected <seq>/img/*.jpg and <seq>/groundtruth_rect.txt)")
    return seqs


def _guess_attr_names(root: Path) -> tuple[str, ...] | None:
    """Attribute names for an OTB-style folder by the attribute file's flag count (11 = DTB70, 12 = UAV123)."""
    for f in root.glob("*/attributes*.txt"):
        n = len([p for p in re.split(r"[,\s]+", f.read_text(errors="replace").strip()) if p])
        for names in (DTB70_ATTRIBUTES, UAV123_ATTRIBUTES, UAVTRACK112_ATTRIBUTES):
            if n == len(names):
                return names
        logger.warning("%s: %d attribute flags match no known benchmark; attributes ignored", f, n)
        return None
    return None


def read_otb(root: Path) -> list[Sequence]:
    """A folder of OTB-style sequences: `<seq>/img/*.jpg` + `<seq>/groundtruth_rect.txt` (+ attributes*.txt)."""
    root = Path(root)
    return _read_otb_like(root, _guess_attr_names(root), [])


def read_dtb70(root: Path) -> list[Sequence]:
    """DTB70 as distributed: `<seq>/img/00001.jpg` + `<seq>/groundtruth_rect.txt`.

    Attribute flags (11, DTB70 order) are read from `<seq>/attributes*.txt` or `<root>/att/<seq>.txt` when present.
    """
    root = Path(root)
    return _read_otb_like(root, DTB70_ATTRIBUTES, [root / "att", root / "anno" / "att"])


# --- UAV123@10fps: data_seq/UAV123_10fps/<video>/, anno/UAV123_10fps/<seq>.txt, configSeqs.m ---------------

_CONFIG_ENTRY = re.compile(
    r"struct\(\s*'name'\s*,\s*'(?P<name>[^']+)'\s*,\s*'path'\s*,\s*'(?P<path>[^']*)'\s*,"
    r"\s*'startFrame'\s*,\s*(?P<start>\d+)\s*,\s*'endFrame'\s*,\s*(?P<end>\d+)"
)


@dataclass(frozen=True)
class ConfigSeq:
    """One entry of UAV123's configSeqs.m: a (sub-)sequence and its 1-based inclusive frame range."""

    name: str
    video: str
    start_frame: int
    end_frame: int


def parse_config_seqs(path: Path) -> dict[str, ConfigSeq]:
    """Parse UAV123's `configSeqs.m` (MATLAB struct list) into name -> frame range."""
    path = Path(path)
    out: dict[str, ConfigSeq] = {}
    text = path.read_text(encoding="utf-8", errors="replace")
    for lineno, line in enumerate(text.splitlines(), start=1):
        if "struct(" not in line:
            continue
        m = _CONFIG_ENTRY.search(line)
        if m is None:
            raise DatasetError(f"{path}:{lineno}: cannot parse configSeqs entry: {line.strip()[:120]!r}")
        video = [p for p in re.split(r"[\\/]+", m["path"]) if p][-1] if m["path"].strip("\\/") else m["name"]
        start, end = int(m["start"]), int(m["end"])
        if start < 1 or end < start:
            raise DatasetError(f"{path}:{lineno}: bad frame range {start}..{end} for {m['name']}")
        out[m["name"]] = ConfigSeq(m["name"], video, start, end)
    if not out:
        raise DatasetError(f"{path}: no struct('name',...) entries found")
    return out


def _first_dir(*cands: Path) -> Path | None:
    for c in cands:
        if c.is_dir():
            return c
    return None


def read_uav123(root: Path) -> list[Sequence]:
    """UAV123@10fps in its official layout (also accepts UAV123 / UAV20L, and the folders one level down).

    `<root>/data_seq/UAV123_10fps/<video>/000001.jpg`, `<root>/anno/UAV123_10fps/<seq>.txt`,
    optional `<root>/anno/UAV123_10fps/att/<seq>.txt` (12 flags), and `<root>/configSeqs.m`, whose frame ranges
    define the sub-sequences (`person12_1`, `person12_2`, ...) that share one video folder. Without configSeqs.m
    only sequences with their own folder can be read (frames 1..N, N = GT lines).
    """
    root = Path(root)
    anno_root = root / "anno"
    data_root = root / "data_seq"
    if not anno_root.is_dir() or not data_root.is_dir():
        raise DatasetError(f"{root}: expected data_seq/ and anno/ folders (UAV123@10fps layout)")
    subs = [p.name for p in anno_root.iterdir() if p.is_dir() and p.name != "att"]
    sub = subs[0] if len(subs) == 1 else None
    if len(subs) > 1:
        sub = "UAV123_10fps" if "UAV123_10fps" in subs else min(subs)
        logger.info("%s has several sets %s; reading %s", anno_root, subs, sub)
    anno_dir = anno_root / sub if sub else anno_root
    data_dir = _first_dir(data_root / sub) if sub else None
    data_dir = data_dir or data_root
    att_dir = anno_dir / "att"
    config_path = next((p for p in (root / "configSeqs.m", anno_dir / "configSeqs.m") if p.is_file()), None)
    config = parse_config_seqs(config_path) if config_path else {}
    anno_files = sorted(anno_dir.glob("*.txt"))
    if not anno_files:
        raise DatasetError(f"{anno_dir}: no annotation files <seq>.txt")
    seqs = []
    for gt_path in anno_files:
        name = gt_path.stem
        gt = read_groundtruth(gt_path)
        if name in config:
            entry = config[name]
            video_dir = data_dir / entry.video
            start, end = entry.start_frame, entry.end_frame
        elif (data_dir / name).is_dir():
            video_dir, start, end = data_dir / name, 1, len(gt)
        else:
            where = (
                f"{config_path} has no entry for it" if config_path else f"{root / 'configSeqs.m'} is missing"
            )
            raise DatasetError(f"{gt_path}: no frame folder {data_dir / name} and {where}")
        if not video_dir.is_dir():
            raise DatasetError(f"frame folder missing: {video_dir} (for {gt_path})")
        all_frames = _images(video_dir)
        if end > len(all_frames):
            raise DatasetError(
                f"{config_path or gt_path}: sequence {name} needs frames {start}..{end} but {video_dir} "
                f"holds {len(all_frames)}"
            )
        frames = all_frames[start - 1 : end]
        _check_lengths(name, frames, gt, gt_path)
        attrs: tuple[str, ...] = ()
        if (att_dir / f"{name}.txt").is_file():
            attrs = read_attributes(att_dir / f"{name}.txt", UAV123_ATTRIBUTES)
        seqs.append(Sequence(name, tuple(frames), gt, attrs))
    return seqs


# --- UAVTrack112: data_seq/<seq>/*.jpg + anno/<seq>.txt -----------------------------------------------------


def read_uavtrack112(root: Path) -> list[Sequence]:
    """UAVTrack112: `<root>/data_seq/<seq>/*.jpg`, `<root>/anno/<seq>.txt`, optional `anno/att/<seq>.txt`."""
    root = Path(root)
    data_dir, anno_dir = root / "data_seq", root / "anno"
    if not data_dir.is_dir() or not anno_dir.is_dir():
        raise DatasetError(f"{root}: expected data_seq/ and anno/ folders (UAVTrack112 layout)")
    att_dir = _first_dir(anno_dir / "att", root / "att")
    seqs = []
    for seq_dir in sorted(p for p in data_dir.iterdir() if p.is_dir()):
        gt_path = anno_dir / f"{seq_dir.name}.txt"
        gt = read_groundtruth(gt_path)
        frames = _images(seq_dir)
        _check_lengths(seq_dir.name, frames, gt, gt_path)
        attrs: tuple[str, ...] = ()
        if att_dir is not None and (att_dir / f"{seq_dir.name}.txt").is_file():
            attrs = read_attributes(att_dir / f"{seq_dir.name}.txt", UAVTRACK112_ATTRIBUTES)
        seqs.append(Sequence(seq_dir.name, tuple(frames), gt, attrs))
    if not seqs:
        raise DatasetError(f"{data_dir}: no sequence folders")
    return seqs


def read_corpus(root: Path) -> list[Sequence]:
    """A corpus of annotated videos (`<name>/video.mp4` + `groundtruth_rect.txt`), decoded once into the local
    frame cache (`tracker.corpus`); for training and validation, never for reported evaluation."""
    seqs = []
    for seq_dir in cached_corpus(root):
        gt_path = seq_dir / "groundtruth_rect.txt"
        gt = read_groundtruth(gt_path)
        frames = _images(seq_dir / "img")
        _check_lengths(seq_dir.name, frames, gt, gt_path)
        seqs.append(Sequence(seq_dir.name, tuple(frames), gt))
    return seqs


def detect_format(root: Path) -> str:
    """Guess the layout of a dataset folder: uav123, uavtrack112, a video corpus, dtb70-like otb."""
    root = Path(root)
    if is_corpus(root):
        return "corpus"
    if (root / "data_seq").is_dir() and (root / "anno").is_dir():
        anno = root / "anno"
        if any(p.is_dir() and p.name.upper().startswith("UAV") for p in anno.iterdir()):
            return "uav123"
        if (root / "configSeqs.m").is_file():
            return "uav123"
        return "uavtrack112"
    if any((p / "groundtruth_rect.txt").is_file() for p in root.iterdir() if p.is_dir()):
        return "otb"
    raise DatasetError(
        f"{root}: unrecognised dataset layout (expected <seq>/img + <seq>/groundtruth_rect.txt, or data_seq/ + anno/)"
    )


def load_dataset(root: str | Path, fmt: str = "auto") -> list[Sequence]:
    """Read every sequence of a dataset folder in the given (or detected) layout."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"dataset folder not found: {root}")
    if fmt not in FORMATS:
        raise DatasetError(f"unknown dataset format {fmt!r}; choose one of {', '.join(FORMATS)}")
    if fmt == "auto":
        fmt = detect_format(root)
        logger.info("dataset %s: detected format %s", root, fmt)
    readers = {"corpus": read_corpus, "otb": read_otb, "uav123": read_uav123, "dtb70": read_dtb70, "uavtrack112": read_uavtrack112}
    return readers[fmt](root)


def select_named(items: list, names: tuple[str, ...] | list[str], where: str, *, exclude: bool = False,
                 error: type[Exception] = TrackerError) -> list:
    """The items (sequences or training tracks, anything with `.name`) whose name is in `names`, or, with
    `exclude`, those whose name is not; an unknown name raises `error` naming it, `where` and the allowed ones."""
    wanted = set(names)
    known = {item.name for item in items}
    unknown = sorted(wanted - known)
    if unknown:
        raise error(f"{where}: {unknown} are not sequences there; allowed: {sorted(known)}")
    return [item for item in items if (item.name in wanted) != exclude]
