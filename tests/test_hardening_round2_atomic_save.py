"""atomic_save writes regular files only, follows symlinks (the link keeps pointing where it did) and
honours the umask."""

from __future__ import annotations

import os
import socket
import stat

import pytest
import torch

from reirl_torch.checkpoints import atomic_save, read_checkpoint

OBJ = {"state_dict": {"w": torch.arange(3.0)}}


def test_new_file_honours_umask(tmp_path):
    for mask in (0o022, 0o077, 0o002):
        old = os.umask(mask)
        try:
            p = atomic_save(OBJ, tmp_path / f"m{mask:o}.ckpt")
        finally:
            os.umask(old)
        assert stat.S_IMODE(p.stat().st_mode) == 0o666 & ~mask


def test_existing_file_keeps_its_mode(tmp_path):
    p = tmp_path / "x.ckpt"
    atomic_save(OBJ, p)
    os.chmod(p, 0o640)
    atomic_save({"state_dict": {"w": torch.zeros(1)}}, p)
    assert stat.S_IMODE(p.stat().st_mode) == 0o640 and torch.equal(read_checkpoint(p)["state_dict"]["w"], torch.zeros(1))


@pytest.mark.parametrize("chain", [1, 2])
def test_symlink_is_followed(tmp_path, chain):
    real = tmp_path / "store" / "real.ckpt"
    real.parent.mkdir()
    atomic_save(OBJ, real)
    link = real
    for i in range(chain):
        new = tmp_path / f"link{i}.ckpt"
        new.symlink_to(link)
        link = new
    atomic_save({"state_dict": {"w": torch.ones(2)}}, link)
    assert link.is_symlink() and os.path.realpath(link) == str(real)
    assert torch.equal(read_checkpoint(real)["state_dict"]["w"], torch.ones(2))
    assert not list(tmp_path.glob(".*.tmp")) and not list(real.parent.glob(".*.tmp"))


def test_dangling_symlink_writes_its_target(tmp_path):
    target = tmp_path / "later.ckpt"
    link = tmp_path / "link.ckpt"
    link.symlink_to(target)
    atomic_save(OBJ, link)
    assert link.is_symlink() and target.is_file()


def _fifo(tmp_path):
    p = tmp_path / "fifo"
    os.mkfifo(p)
    return p


def _socket(tmp_path):
    p = tmp_path / "sock"
    s = socket.socket(socket.AF_UNIX)
    s.bind(str(p))
    return p


def _dir(tmp_path):
    p = tmp_path / "adir"
    p.mkdir()
    return p


@pytest.mark.parametrize("make,kind", [(lambda t: "/dev/null", "character device"), (_fifo, "FIFO"),
                                       (_socket, "socket"), (_dir, "directory")], ids=["dev-null", "fifo", "socket", "dir"])
def test_non_regular_destinations_are_refused(tmp_path, make, kind):
    dest = make(tmp_path)
    before = os.stat(dest)
    with pytest.raises(ValueError, match=f"{kind}.*regular files only"):
        atomic_save(OBJ, dest)
    after = os.stat(dest)
    assert stat.S_IFMT(after.st_mode) == stat.S_IFMT(before.st_mode) and after.st_ino == before.st_ino


def test_symlink_to_a_device_is_refused(tmp_path):
    link = tmp_path / "null.ckpt"
    link.symlink_to("/dev/null")
    with pytest.raises(ValueError, match="character device"):
        atomic_save(OBJ, link)
    assert link.is_symlink() and os.readlink(link) == "/dev/null"


@pytest.mark.parametrize("links", [("a", "b"), ("self",)])
def test_symlink_loop_is_a_clear_error(tmp_path, links):
    """A link chain that leads back to itself: one ValueError naming the loop (was a raw ELOOP OSError)."""
    from reirl_torch.checkpoints import atomic_save

    names = [tmp_path / n for n in links]
    for here, there in zip(names, names[1:] + names[:1]):
        os.symlink(there, here)
    with pytest.raises(ValueError, match="symlink loop"):
        atomic_save({"x": 1}, names[0])
    assert all(p.is_symlink() for p in names) and sorted(os.listdir(tmp_path)) == sorted(links)


def test_trailing_slash_names_a_directory_not_a_file(tmp_path):
    from reirl_torch.checkpoints import atomic_save

    with pytest.raises(ValueError, match="ends in '/'"):
        atomic_save({"x": 1}, str(tmp_path / "out") + "/")
    assert not (tmp_path / "out").exists()
