"""FMUs unpacked once per content and reused (orchestrator/unpack.py): the cache, its bytecode,
two runs starting at once, the size limit, and a file that is not an FMU."""
from __future__ import annotations

import multiprocessing
import zipfile

import pytest

from conftest import fmu_path
from orchestrator import unpack


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("TELEOP_FMU_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def test_an_fmu_is_unpacked_once_with_its_bytecode_and_reused(cache):
    folder, private = unpack.unpacked(fmu_path("Operator"))
    assert not private and folder.parent == cache
    assert (folder / "modelDescription.xml").is_file()
    assert list((folder / "resources").rglob("*.cpython-*.pyc")), "bundled sources not compiled"
    marker = folder / "resources" / "marker"
    marker.write_text("the same folder")
    again, _ = unpack.unpacked(fmu_path("Operator"))
    assert again == folder and marker.is_file()
    other, _ = unpack.unpacked(fmu_path("Environment"))
    assert other != folder


def _unpack_in_child(path: str, queue) -> None:
    folder, _ = unpack.unpacked(path)
    queue.put(str(folder))


def test_runs_that_start_at_once_get_one_complete_copy(cache):
    ctx = multiprocessing.get_context("spawn")
    queue = ctx.Queue()
    children = [ctx.Process(target=_unpack_in_child, args=(str(fmu_path("MasterPlant")), queue)) for _ in range(4)]
    for child in children:
        child.start()
    for child in children:
        child.join(120)
        assert child.exitcode == 0
    folders = {queue.get(timeout=5) for _ in children}
    assert len(folders) == 1
    assert [p.name for p in cache.iterdir()] == [next(iter(folders)).rsplit("/", 1)[1]]   # no staging left


def test_an_fmu_that_would_unpack_beyond_the_limit_is_refused_before_writing(cache, tmp_path, monkeypatch):
    bomb = tmp_path / "Bomb.fmu"
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("modelDescription.xml", "<fmiModelDescription/>")
        z.writestr("resources/zeros.bin", bytes(4 * 2 ** 20))
    monkeypatch.setattr(unpack, "UNPACK_LIMIT", 2 ** 20)
    with pytest.raises(unpack.UnpackError, match=r"Bomb.fmu: unpacks to \d+ bytes, more than the limit of 1048576"):
        unpack.unpacked(bomb)
    assert not any(cache.rglob("zeros.bin"))


def test_a_file_that_is_not_a_zip_is_named(cache, tmp_path):
    fake = tmp_path / "Fake.fmu"
    fake.write_text("not a zip")
    with pytest.raises(unpack.UnpackError, match="Fake.fmu: not an FMU"):
        unpack.unpacked(fake)


def test_without_a_writable_cache_each_run_gets_a_private_copy(tmp_path, monkeypatch):
    blocked = tmp_path / "file"
    blocked.write_text("a file where the cache folder would go")
    monkeypatch.setenv("TELEOP_FMU_CACHE", str(blocked / "cache"))
    folder, private = unpack.unpacked(fmu_path("Operator"))
    assert private and (folder / "modelDescription.xml").is_file()
    unpack.release(folder, private)
    assert not folder.exists()
