"""An FMU's files and model description, read once per build and reused by every run.

Use: `unpacked(path)` -> the folder holding the FMU's files; `model_description(path)` ->
fmpy's reading of its modelDescription.xml; `named_values(path)` -> the names of the values of
its Integers that have them (this project's annotation, which fmpy does not read).

Unpacking an FMU and parsing its model description are a run's fixed cost, paid again by
every run of a sweep: `unpacked` keeps one copy per FMU content (SHA-256) under the cache
folder (`TELEOP_FMU_CACHE`, else `$XDG_CACHE_HOME/teleop-fmi/fmus`, else
`~/.cache/teleop-fmi/fmus`), written under a temporary name and renamed into place, so that
two runs starting at once both get a complete copy. Python sources under `resources/` are
compiled there once (a pythonfmu FMU imports its bundled code at every instantiation, and
`PYTHONDONTWRITEBYTECODE` would otherwise make every run compile it again). The folder may be
deleted at any time; a run then unpacks again. Where the cache folder cannot be written, each
run unpacks into a folder of its own, which `release` removes.

An FMU whose files would unpack to more than `UNPACK_LIMIT` bytes is refused before anything
is written (a small zip can unpack to gigabytes).
"""
from __future__ import annotations

import compileall
import hashlib
import os
import shutil
import tempfile
import zipfile
import xml.etree.ElementTree as ET
from functools import lru_cache
from pathlib import Path

from fmpy import read_model_description

UNPACK_LIMIT = 512 * 2 ** 20   # bytes; the largest FMU of this project unpacks to about 3 MB
_COMPLETE = ".unpacked"        # written last: a folder without it is not used


class UnpackError(ValueError):
    """An FMU that is not a zip, or would unpack beyond the limit."""


def cache_root() -> Path:
    explicit = os.environ.get("TELEOP_FMU_CACHE")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "teleop-fmi" / "fmus"


def _stamp(path: Path) -> tuple[str, int, int]:
    st = path.stat()
    return str(path.resolve()), st.st_size, st.st_mtime_ns


@lru_cache(maxsize=256)
def _digest(stamp: tuple[str, int, int]) -> str:
    h = hashlib.sha256()
    with open(stamp[0], "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:24]


def _unpack_into(path: Path, folder: Path) -> None:
    try:
        with zipfile.ZipFile(path) as z:
            size = sum(info.file_size for info in z.infolist())
            if size > UNPACK_LIMIT:
                raise UnpackError(f"{path}: unpacks to {size} bytes, more than the limit of {UNPACK_LIMIT} bytes "
                                  "(orchestrator.unpack.UNPACK_LIMIT)")
            z.extractall(folder)
    except zipfile.BadZipFile:
        raise UnpackError(f"{path}: not an FMU (not a zip archive)") from None
    resources = folder / "resources"
    if resources.is_dir():
        compileall.compile_dir(str(resources), quiet=2, workers=1)


def unpacked(path: Path) -> tuple[Path, bool]:
    """(folder with the FMU's files, whether it is private to the caller and to be released)."""
    path = Path(path)
    root = cache_root()
    final = root / _digest(_stamp(path))
    if (final / _COMPLETE).is_file():
        return final, False
    try:
        root.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=final.name + ".", dir=root))
    except OSError:   # no writable cache: a private copy for this run
        private = Path(tempfile.mkdtemp(prefix="fmu_"))
        try:
            _unpack_into(path, private)
        except BaseException:
            shutil.rmtree(private, ignore_errors=True)
            raise
        return private, True
    try:
        _unpack_into(path, staging)
        (staging / _COMPLETE).touch()
        try:
            os.rename(staging, final)
        except OSError:   # another run put its copy there first (or left an incomplete one)
            if not (final / _COMPLETE).is_file():
                shutil.rmtree(final, ignore_errors=True)
                try:
                    os.rename(staging, final)
                except OSError:
                    pass
            if not (final / _COMPLETE).is_file():
                raise UnpackError(f"{path}: could not unpack into {final}") from None
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return final, False


def release(folder: Path, private: bool) -> None:
    if private:
        shutil.rmtree(folder, ignore_errors=True)


@lru_cache(maxsize=256)
def _read(stamp: tuple[str, int, int]):
    return read_model_description(stamp[0])


def model_description(path: Path):
    """fmpy's ModelDescription of the FMU (or of a modelDescription.xml), parsed once per file
    version; callers must not change it."""
    return _read(_stamp(Path(path)))


CHOICES_TOOL = "org.teleop-fmi.choices"   # as fmus/fmisupport/fmi.py writes it


@lru_cache(maxsize=256)
def _named_values(stamp: tuple[str, int, int]) -> dict[str, dict[str, int]]:
    path = Path(stamp[0])
    if zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as z:
            text = z.read("modelDescription.xml")
    else:
        text = path.read_bytes()
    root = ET.fromstring(text)
    out = {}
    for holder in (*root.findall(f"VendorAnnotations/Tool[@name='{CHOICES_TOOL}']/NamedValues"),
                   *root.findall(f"Annotations/Annotation[@type='{CHOICES_TOOL}']/NamedValues")):
        for variable in holder.findall("Variable"):
            out[variable.get("name")] = {item.get("name"): int(item.get("value")) for item in variable}
    return out


def named_values(path: Path) -> dict[str, dict[str, int]]:
    """variable -> {name: value} for the Integers whose values have names (a profile kind, a
    loss model): what lets a system file say `d_profile = "step"`; {} for FMUs without them."""
    return _named_values(_stamp(Path(path)))
