"""Issue 17, faults: ``kill -9`` of ``mdh run`` at several points and a full disk.

After a kill: no child of the killed process is alive, no file under a final name is incomplete,
and the next run into the same folder succeeds and removes what the killed one left (temporary
files beside the outputs, BVH folders in /dev/shm). A run on a full disk exits 2 with one line and
leaves no incomplete file under a final name. The kill points are conditions seen from outside
(a child process exists; the MP4's temporary file exists), polled, not times.
"""

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from synthetic.fastcase import SynthSpec, make_case

ROOT = Path(__file__).resolve().parents[1]
#: Final names a run writes (a file under one of them must be complete).
FINALS = ("tracks.csv", "poses.csv", "cameras.csv", "distances.csv", "summary.json", "overlay.mp4",
          "animation.gif", "min_distance.png")
#: Longest wait for a kill point or for a killed process's children to go (s); not a timing assert.
WAIT_S = 120.0

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux /proc and prctl")


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    return make_case(SynthSpec(video=True, n_frames=10), tmp_path_factory.mktemp("killcase"))


def _env():
    return dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))


def _start(case, out):
    return subprocess.Popen([sys.executable, "-m", "mdh_core.cli", "run", str(case), "--out", str(out)],
                            cwd=ROOT, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _children(pid):
    """PIDs of the live children of ``pid`` (every thread's)."""
    out = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out |= {int(x) for x in (task / "children").read_text().split()}
        except OSError:
            pass
    return out


def _alive(pid):
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _wait_for(cond, proc):
    t_end = time.monotonic() + WAIT_S
    while time.monotonic() < t_end:
        got = cond()
        if got:
            return got
        if proc.poll() is not None:
            return None
        time.sleep(0.005)
    return None


def _check_finals_complete(out):
    """Every file under a final name reads completely."""
    import cv2

    from mdh_core.io.tables import (
        read_camera_poses,
        read_distances,
        read_poses,
        read_tracks,
    )

    readers = {"tracks.csv": read_tracks, "poses.csv": read_poses, "cameras.csv": read_camera_poses,
               "distances.csv": read_distances}
    for name in FINALS:
        p = out / name
        if not p.exists():
            continue
        if name in readers:
            readers[name](p)
        elif name == "summary.json":
            import json
            json.loads(p.read_text())
        elif name == "overlay.mp4":
            cap = cv2.VideoCapture(str(p))
            assert cap.isOpened() and cap.get(cv2.CAP_PROP_FRAME_COUNT) > 0, name
            cap.release()
        else:
            from PIL import Image
            with Image.open(p) as im:
                im.load()


def _kill_at(case, out, point):
    """Start ``mdh run``, kill -9 it at ``point``; return (pid, its children at the kill, reached)."""
    proc = _start(case, out)
    if point == "child":       # the distance stage's graph process (or any forked helper)
        cond = lambda: _children(proc.pid)
    else:                      # the MP4's temporary file beside overlay.mp4
        pat = re.compile(rf"^\.overlay\.mdh{proc.pid}-.*\.mp4$")
        cond = lambda: [p for p in (out.iterdir() if out.is_dir() else ()) if pat.match(p.name)]
    reached = _wait_for(cond, proc)
    kids = _children(proc.pid)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    if point == "child" and reached:
        kids |= set(reached)
    return proc.pid, kids, bool(reached)


@pytest.mark.parametrize("point", ["child", "mp4"])
def test_kill_9_leaves_nothing_behind(case, tmp_path, point):
    out = tmp_path / "results"
    pid, kids, reached = _kill_at(case, out, point)
    assert reached, f"mdh run finished before the kill point {point!r}"
    if point == "child":
        assert kids
    t_end = time.monotonic() + WAIT_S
    while any(_alive(k) for k in kids) and time.monotonic() < t_end:
        time.sleep(0.01)
    assert not [k for k in kids if _alive(k)], "a child outlived the killed mdh"
    _check_finals_complete(out)
    if point == "mp4":
        assert not (out / "overlay.mp4").exists()
        assert [p for p in out.iterdir() if p.name.startswith(".overlay.")], "the temporary MP4 should be left"

    # the next run cleans up what the killed one left, and succeeds
    p = subprocess.run([sys.executable, "-m", "mdh_core.cli", "run", str(case), "--out", str(out)],
                       check=False, cwd=ROOT, env=_env(), capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    leftovers = [q.name for q in out.iterdir() if f".mdh{pid}-" in q.name or q.name == ".mdh.lock"]
    assert leftovers == []
    assert not [q for q in Path("/dev/shm").glob(f"mdh_bvh_{pid}_*")]
    _check_finals_complete(out)
    assert (out / "overlay.mp4").is_file() and (out / "summary.json").is_file()


def test_stale_temporaries_of_dead_writers_are_removed(tmp_path):
    """Unit check of the clean-up rule: a dead writer's temporaries go, a live one's stay."""
    from mdh_core.distance.engine import remove_stale_bvh_dirs
    from mdh_core.io.tables import remove_stale_temporaries

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (tmp_path / f".poses.csv.mdh{dead.pid}-abc.tmp").write_text("half")
    (tmp_path / f".overlay.mdh{dead.pid}-x.mp4").write_bytes(b"\0")
    (tmp_path / f".T1.mdh{dead.pid}-q").mkdir()
    mine = tmp_path / f".cameras.csv.mdh{os.getppid()}-abc.tmp"   # a live process (pytest's parent)
    mine.write_text("busy")
    (tmp_path / ".hidden").write_text("not ours")
    removed = remove_stale_temporaries(tmp_path)
    assert len(removed) == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([mine.name, ".hidden"])
    bvh = tmp_path / f"mdh_bvh_{dead.pid}_xyz"
    bvh.mkdir()
    (bvh / "0.bvh").write_bytes(b"\0")
    live = tmp_path / f"mdh_bvh_{os.getppid()}_abc"
    live.mkdir()
    assert remove_stale_bvh_dirs(str(tmp_path)) == [str(bvh)]
    assert live.is_dir()


def test_children_die_with_their_parent(tmp_path):
    """The graph process of a parent killed by SIGKILL goes too (PR_SET_PDEATHSIG), and sees EOF."""
    code = ("import os, sys, time\n"
            "from mdh_core.show.plotproc import PlotProcess\n"
            "p = PlotProcess()\n"
            "print(p.process.pid, flush=True)\n"
            "time.sleep(600)\n")
    parent = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, env=_env(), stdout=subprocess.PIPE, text=True)
    child = int(parent.stdout.readline())
    assert _alive(child)
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait()
    parent.stdout.close()
    t_end = time.monotonic() + WAIT_S
    while _alive(child) and time.monotonic() < t_end:
        time.sleep(0.01)
    assert not _alive(child)


@pytest.mark.skipif(os.geteuid() != 0 or shutil.which("unshare") is None, reason="needs root for a private mount")
@pytest.mark.parametrize("free_kb", [30, 150])
def test_disk_full(case, tmp_path, free_kb):
    """A 1 MB tmpfs filled up to ``free_kb``: early (cameras.csv) or late (overlay.mp4) out of space."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    listing, check = tmp_path / "listing.txt", tmp_path / "check.txt"
    cmd = (f"mount -t tmpfs -o size=1m tmpfs {mnt} && "
           f"dd if=/dev/zero of={mnt}/fill bs=1k count={1024 - free_kb} 2>/dev/null; "
           f"{sys.executable} -m mdh_core.cli run {case} --out {mnt}/o >/dev/null; rc=$?; "
           f"{sys.executable} -c \"import sys; sys.path[:0] = {sys.path!r}; "
           f"from tests.test_faults_kill import _check_finals_complete; from pathlib import Path; "
           f"_check_finals_complete(Path('{mnt}/o'))\" > {check} 2>&1; "
           f"ls -a {mnt}/o > {listing}; exit $rc")
    p = subprocess.run(["unshare", "-m", "sh", "-c", cmd], check=False, cwd=ROOT, env=_env(),
                       capture_output=True, text=True)
    if "mount:" in p.stderr:
        pytest.skip(f"no private mount here: {p.stderr.strip()}")
    err = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2, p.stderr
    assert len(err) == 1 and err[0].startswith("mdh: error: ") and "disk full" in err[0], err
    assert check.read_text() == ""                            # every file under a final name is complete
    names = listing.read_text().split()
    assert [n for n in names if n.startswith(".") and n not in (".", "..")] == [], names  # no temporaries
    assert "summary.json" not in names
