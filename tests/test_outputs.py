"""The output-folder policy (``jaxcool.io.outdir``): refuse, force, resume, atomic writes."""

import pytest

from jaxcool.io.outdir import MANIFEST, atomic_write, clear, prepare, write_npz, write_text


def test_new_folder_is_created_and_discarded_if_unused(tmp_path):
    od = prepare(tmp_path / "a" / "b")
    assert od.path.is_dir() and od.created == tmp_path / "a"
    od.discard_if_empty()
    assert not (tmp_path / "a").exists()


def test_a_file_or_an_uncreatable_folder_is_refused(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(ValueError, match="not a folder"):
        prepare(tmp_path / "f")
    with pytest.raises(ValueError, match="cannot create"):
        prepare(tmp_path / "f" / "sub")


def test_non_empty_refused_unless_force_or_resume(tmp_path):
    write_text(tmp_path / "metrics.json", "{}")
    write_text(tmp_path / "sub" / "history.csv", "x")
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not empty.*--force"):
        prepare(tmp_path)
    with pytest.raises(ValueError, match="--resume"):
        prepare(tmp_path, resumable=True)
    prepare(tmp_path, resume=True)
    assert (tmp_path / "metrics.json").exists()  # resume keeps the run
    prepare(tmp_path, force=True)
    # force deletes only what jaxcool listed in its manifests
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["notes.txt"]


def test_atomic_write_leaves_no_partial_file(tmp_path):
    p = tmp_path / "x.txt"
    write_text(p, "old")

    def broken(t):
        t.write_text("half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(p, broken)
    assert p.read_text() == "old"
    assert sorted(q.name for q in tmp_path.iterdir()) == [MANIFEST, "x.txt"]


def test_npz_keeps_its_name_and_is_listed(tmp_path):
    import numpy as np

    write_npz(tmp_path / "t.npz", a=np.arange(3))
    assert np.load(tmp_path / "t.npz")["a"].tolist() == [0, 1, 2]
    assert "t.npz" in (tmp_path / MANIFEST).read_text()
    assert clear(tmp_path) == 2 and not list(tmp_path.iterdir())
