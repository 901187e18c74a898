"""The training corpus: annotated videos (`<name>/video.mp4` + `groundtruth_rect.txt`), decoded once into a
local frame cache outside git, keyed by the video file's hash, laid out as OTB-style sequence folders so
every reader of `<seq>/img/*.jpg` (training tracks, validation OPE) takes them unchanged; see docs/training.md.
"""
from __future__ import annotations

import hashlib
import logging
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2

from tracker.types import DatasetError

log = logging.getLogger(__name__)

VIDEO_NAME = "video.mp4"
GT_NAME = "groundtruth_rect.txt"
DONE_MARKER = "DONE"
JPEG_QUALITY = 95
CACHE_ENV = "FOLLOWME_CACHE_DIR"


@dataclass(frozen=True)
class CorpusVideo:
    """One annotated video of the corpus."""

    name: str
    video: Path
    groundtruth: Path


def cache_root() -> Path:
    """Where decoded frames live: $FOLLOWME_CACHE_DIR, else $XDG_CACHE_HOME/followme, else ~/.cache/followme."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "followme"


def is_corpus(root: str | Path) -> bool:
    """True for a folder whose sub-folders hold `video.mp4` + `groundtruth_rect.txt` (or such a folder itself)."""
    root = Path(root)
    if not root.is_dir():
        return False
    if (root / VIDEO_NAME).is_file():
        return True
    return any((p / VIDEO_NAME).is_file() for p in root.iterdir() if p.is_dir())


def list_corpus(root: str | Path) -> list[CorpusVideo]:
    """Every video folder under `root` (or `root` itself when it is one), sorted by name."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"corpus folder not found: {root}")
    dirs = [root] if (root / VIDEO_NAME).is_file() else sorted(p for p in root.iterdir() if (p / VIDEO_NAME).is_file())
    if not dirs:
        raise DatasetError(f"{root}: no corpus videos (expected <name>/{VIDEO_NAME} + <name>/{GT_NAME})")
    videos = []
    for d in dirs:
        gt = d / GT_NAME
        if not gt.is_file():
            raise DatasetError(f"{d}: {VIDEO_NAME} without {GT_NAME}")
        videos.append(CorpusVideo(d.name, d / VIDEO_NAME, gt))
    return videos


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of a file's bytes (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _gt_lines(path: Path) -> list[str]:
    return [ln for ln in path.read_text(encoding="utf-8", errors="replace").splitlines() if ln.strip()]


def decode_video(video: CorpusVideo, dest: Path) -> int:
    """Decode every frame of `video` into `dest/img/NNNNNN.jpg` and copy its ground truth; the frame count
    must equal the ground truth's line count (DatasetError otherwise). Returns the frame count."""
    n_gt = len(_gt_lines(video.groundtruth))
    cap = cv2.VideoCapture(str(video.video))
    if not cap.isOpened():
        raise DatasetError(f"cannot open video {video.video} (OpenCV has no decoder for it?)")
    img_dir = dest / "img"
    img_dir.mkdir(parents=True, exist_ok=True)
    n = 0
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            n += 1
            if not cv2.imwrite(str(img_dir / f"{n:06d}.jpg"), frame, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY]):
                raise DatasetError(f"cannot write a decoded frame to {img_dir}")
    finally:
        cap.release()
    if n != n_gt:
        raise DatasetError(f"{video.video}: decoded {n} frames but {video.groundtruth} has {n_gt} boxes")
    shutil.copyfile(video.groundtruth, dest / GT_NAME)
    return n


def cached_sequence(video: CorpusVideo, root: Path | None = None) -> Path:
    """The OTB-style folder of `video`'s decoded frames, decoding it first if the cache lacks it.

    The folder is `<cache>/corpus/<hash16>/<name>/` (hash of the video file, so a changed video is decoded
    anew and the folder name stays the video's name); it is written under a temporary name and renamed into
    place when complete, so an interrupted decode leaves nothing that looks finished."""
    root = (root or cache_root()) / "corpus"
    key = file_sha256(video.video)[:16]
    final = root / key / video.name
    if (final / DONE_MARKER).is_file():
        return final
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{video.name}.", dir=final.parent))
    try:
        n = decode_video(video, tmp)
        (tmp / DONE_MARKER).write_text(f"{n} frames from {video.video} sha256 {key}\n")
        if final.exists():  # another process finished first, or a stale partial folder
            shutil.rmtree(final, ignore_errors=True)
        os.replace(tmp, final)
        log.info("corpus: decoded %s (%d frames) into %s", video.name, n, final)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return final


def cached_corpus(root: str | Path, names: tuple[str, ...] | list[str] = (), *, exclude: bool = False,
                  cache: Path | None = None) -> list[Path]:
    """Decoded OTB-style folders of the corpus at `root`: all videos, only `names`, or all but `names`
    (`exclude`). An unknown name is a DatasetError naming it and the videos there."""
    videos = list_corpus(root)
    if names:
        known = {v.name for v in videos}
        unknown = sorted(set(names) - known)
        if unknown:
            raise DatasetError(f"{root}: {unknown} are not videos of the corpus; allowed: {sorted(known)}")
        videos = [v for v in videos if (v.name in set(names)) != exclude]
    return [cached_sequence(v, cache) for v in videos]
