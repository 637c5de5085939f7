"""A bake's bricks on disk and in memory: the checkpoint directory, the per-probe result arrays and
which probes are left to bake."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from .. import conventions as cv
from .._io import atomic_path
from ..errors import InvalidArgumentError, VolumeFormatError
from ..volume import VISIBILITY_ORDER, read_npz, write_npz

__all__ = ["Checkpoint", "bake_manifest", "result_layout", "check_volume_fits", "bricks_left", "place_bricks"]

CHECKPOINT_FORMAT = "shprobe.bake_checkpoint"
CHECKPOINT_VERSION = 2


def bake_manifest(settings_dict: dict, grid_dict: dict, fingerprint: str) -> dict:
    """What a checkpoint must match to be resumed: the format, the settings, the grid and the scene."""
    return json.loads(json.dumps({
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_VERSION,
        "settings": settings_dict,
        # stitching comes after tracing: a resume may switch it (AdaptiveGrid.seamless)
        "grid": {k: v for k, v in grid_dict.items() if k != "seamless"},
        "scene_fingerprint": fingerprint,
    }))


class Checkpoint:
    """A directory of finished bricks: ``manifest.json`` plus ``brick_<start>_<stop>.npz`` files."""

    FIELDS = ("coefficients", "standard_error", "sample_count", "state", "offsets", "backface_fraction",
              "visibility", "segments", "passes")  # and "visibility_map" when the settings ask for one

    def __init__(self, path: Path, manifest: dict):
        self.path = Path(path)
        self.manifest = manifest

    @classmethod
    def open(cls, path: str | os.PathLike, manifest: dict, *, resume: bool) -> tuple["Checkpoint", list[tuple[int, int, dict]]]:
        """The checkpoint at ``path`` for the bake ``manifest`` describes (:func:`bake_manifest`) and, with
        ``resume``, the ``(start, stop, arrays)`` bricks found there; without, earlier files are cleared."""
        path = Path(path)
        mpath = path / "manifest.json"
        bricks: list[tuple[int, int, dict]] = []
        if resume and mpath.is_file():
            try:
                old = json.loads(mpath.read_text())
            except (OSError, ValueError) as exc:
                raise VolumeFormatError(mpath, f"unreadable checkpoint manifest ({exc})") from None
            for key in ("format", "format_version", "settings", "grid", "scene_fingerprint"):
                if old.get(key) != manifest.get(key):
                    raise VolumeFormatError(
                        mpath, f"checkpoint was written for a different bake ({key} differs); remove it or drop --resume"
                    )
            fields = cls.FIELDS + (("visibility_map",) if manifest["settings"].get("visibility_map_size") else ())
            for f in sorted(path.glob("brick_*.npz")):
                arrays, meta = read_npz(f, expect_format=CHECKPOINT_FORMAT, expect_version=CHECKPOINT_VERSION)
                start, stop = int(meta["start"]), int(meta["stop"])
                n = stop - start
                for name in fields:
                    if name not in arrays or arrays[name].shape[:1] != (n,):
                        raise VolumeFormatError(f, f"brick array {name!r} missing or of the wrong length")
                bricks.append((start, stop, arrays))
        else:
            cls._clear(path)
        path.mkdir(parents=True, exist_ok=True)
        with atomic_path(mpath) as tmp:
            tmp.write_text(json.dumps(manifest, sort_keys=True, indent=1))
        return cls(path, manifest), bricks

    def write_brick(self, start: int, stop: int, arrays: dict) -> None:
        meta = {"format": CHECKPOINT_FORMAT, "format_version": CHECKPOINT_VERSION, "start": start, "stop": stop}
        write_npz(self.path / f"brick_{start:010d}_{stop:010d}.npz", arrays, meta, compress=False)

    @staticmethod
    def _clear(path: Path) -> None:
        """Delete an earlier checkpoint's files at ``path``; refuse to touch anything else."""
        if not path.exists():
            return
        if not path.is_dir():
            raise InvalidArgumentError("checkpoint", f"{path} exists and is not a directory")
        ours = [path / "manifest.json", *path.glob("brick_*.npz")]
        others = [p for p in path.iterdir() if p not in ours and not p.name.startswith(".")]
        if others:
            raise InvalidArgumentError(
                "checkpoint", f"{path} holds files that are not a shprobe bake checkpoint (e.g. {others[0].name})"
            )
        for p in ours:
            p.unlink(missing_ok=True)

    def remove(self) -> None:
        """Delete the checkpoint's files and, if then empty, its directory."""
        self._clear(self.path)
        try:
            self.path.rmdir()
        except OSError:
            pass


def physical_memory() -> int | None:
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):  # not POSIX
        return None


def result_layout(coeff_count: int, map_size: int = 0) -> dict[str, tuple[tuple[int, ...], type]]:
    """The bake's per-probe host arrays: name -> (shape after the probe axis, dtype)."""
    maps = {"visibility_map": ((map_size + 2, map_size + 2, 2), np.float32)} if map_size else {}
    return {
        "coefficients": ((coeff_count, 3), np.float32),
        "standard_error": ((coeff_count, 3), np.float32),
        "sample_count": ((), np.int64),
        "state": ((), np.uint8),
        "offsets": ((3,), np.float32),
        "backface_fraction": ((), np.float32),
        "visibility": ((cv.coeff_count(VISIBILITY_ORDER), 2), np.float32),
        **maps,
        "segments": ((), np.int64),
        "passes": ((), np.int32),
    }


def check_volume_fits(probe_count: int, coeff_count: int, map_size: int) -> None:
    """Refuse, before anything is written, a grid whose volume cannot fit this machine's memory."""
    # the bake's per-probe host arrays, held twice while the volume is assembled
    layout = result_layout(coeff_count, map_size)
    per_probe = sum(int(np.prod(tail)) * np.dtype(dtype).itemsize for tail, dtype in layout.values())
    need = 2 * probe_count * per_probe
    have = physical_memory()
    if have is not None and need > have:
        raise InvalidArgumentError(
            "grid", f"has {probe_count:,} probes: their volume needs about {need / 2**30:,.1f} GiB, more than this "
            f"machine's {have / 2**30:,.1f} GiB; use a coarser spacing")


def bricks_left(done: np.ndarray, brick_size: int) -> list[tuple[int, int]]:
    """``(start, stop)`` bricks of at most ``brick_size`` probes over the runs of probes not ``done [n]``."""
    todo: list[tuple[int, int]] = []
    idx = np.nonzero(~done)[0]
    if idx.size:
        breaks = np.nonzero(np.diff(idx) != 1)[0] + 1
        for run in np.split(idx, breaks):
            for b in range(int(run[0]), int(run[-1]) + 1, brick_size):
                todo.append((b, min(b + brick_size, int(run[-1]) + 1)))
    return todo


def place_bricks(out: dict[str, np.ndarray], bricks: list[tuple[int, int, dict]],
                 where: str | os.PathLike | None) -> np.ndarray:
    """Copy finished ``(start, stop, arrays)`` bricks into the result arrays ``out`` (each ``[probe_count, ...]``):
    the mask ``[probe_count]`` of probes done. ``where`` names the checkpoint in errors."""
    n = next(iter(out.values())).shape[0]
    done = np.zeros(n, dtype=bool)
    for start, stop, arrays in bricks:
        if stop > n or start < 0 or stop <= start:
            raise VolumeFormatError(where, f"brick {start}..{stop} outside the grid's {n} probes")
        for k in out:
            out[k][start:stop] = arrays[k]
        done[start:stop] = True
    return done
