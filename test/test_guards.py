"""mannequin.guards without ROS: request-named output paths stay inside the results
directory, the admission gate answers every caller (queued or busy), duplicates refused,
callback exceptions answered."""

import threading
import time
from types import SimpleNamespace

import pytest

from mannequin.guards import AdmissionGate, Busy, answer_errors, output_path, require_unique, write_output


@pytest.fixture()
def dirs(tmp_path):
    root, outside = tmp_path / "results", tmp_path / "outside"
    root.mkdir()
    outside.mkdir()
    return root, outside


def _tree(path):
    return sorted(str(p.relative_to(path)) for p in path.rglob("*"))


def test_relative_name_resolves_inside_and_creates_its_directories(dirs):
    root, _ = dirs
    p = output_path(root, "trial_1/scans/scan.PLY", (".ply",))
    assert p == root.resolve() / "trial_1" / "scans" / "scan.PLY"
    assert p.parent.is_dir() and not p.exists()
    assert write_output(p, lambda tmp: open(tmp, "w").write("data")) == str(p)
    assert p.read_text() == "data"
    assert _tree(root) == ["trial_1", "trial_1/scans", "trial_1/scans/scan.PLY"]  # no temporary left


@pytest.mark.parametrize(
    "name, word",
    [
        ("/etc/x.png", "absolute"),
        ("~/x.png", "absolute"),
        ("../x.png", "'..'"),
        ("a/../../x.png", "'..'"),
        ("../../etc/x", "'..'"),
        ("sub/", "directory"),
        (".", "directory"),
        ("sub/.", "directory"),
        ("x.exe", "extension"),
        ("noext", "extension"),
        ("", "empty"),
        ("   ", "empty"),
        (" x.png", "white space"),
        ("a\x00.png", "NUL"),
    ],
)
def test_bad_names_are_refused_with_the_reason_and_nothing_is_created(dirs, name, word):
    root, outside = dirs
    with pytest.raises(ValueError, match=word) as info:
        output_path(root, name, (".png",), "heatmap_path")
    assert "heatmap_path" in str(info.value)
    assert _tree(root) == [] and _tree(outside) == []


def test_existing_directory_name_is_refused(dirs):
    root, _ = dirs
    (root / "maps.png").mkdir()
    with pytest.raises(ValueError, match="is a directory"):
        output_path(root, "maps.png", (".png",))


def test_symlinked_directory_leading_out_is_refused(dirs):
    root, outside = dirs
    (root / "link").symlink_to(outside, target_is_directory=True)
    with pytest.raises(ValueError, match="symlink"):
        output_path(root, "link/x.png", (".png",))
    with pytest.raises(ValueError, match="symlink"):
        output_path(root, "link/deeper/x.png", (".png",))
    assert _tree(outside) == []


def test_symlinked_file_leading_out_is_refused(dirs):
    root, outside = dirs
    victim = outside / "victim.png"
    victim.write_text("keep")
    (root / "x.png").symlink_to(victim)
    with pytest.raises(ValueError, match="symlink"):
        output_path(root, "x.png", (".png",))
    assert victim.read_text() == "keep"


def test_write_replaces_a_link_planted_after_the_check_instead_of_following_it(dirs):
    root, outside = dirs
    victim = outside / "victim.png"
    victim.write_text("keep")
    p = output_path(root, "x.png", (".png",))
    p.symlink_to(victim)  # swapped in between the check and the write
    write_output(p, lambda tmp: open(tmp, "w").write("new"))
    assert victim.read_text() == "keep"
    assert not p.is_symlink() and p.read_text() == "new"


def test_link_inside_the_root_is_allowed(dirs):
    root, _ = dirs
    (root / "real").mkdir()
    (root / "alias").symlink_to(root / "real", target_is_directory=True)
    p = output_path(root, "alias/x.png", (".png",))
    assert str(p).startswith(str(root.resolve()))


def test_a_regular_file_in_the_way_is_a_clear_error(dirs):
    root, _ = dirs
    (root / "file").write_text("x")
    with pytest.raises(ValueError, match="cannot be created"):
        output_path(root, "file/x.png", (".png",), "heatmap_path")


def test_a_failing_writer_leaves_no_temporary_file(dirs):
    root, _ = dirs
    p = output_path(root, "x.png", (".png",))

    def fail(tmp):
        open(tmp, "w").write("half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        write_output(p, fail)
    assert _tree(root) == []


# --------------------------------------------------------------------------- admission gate
def test_gate_queues_up_to_its_depth_and_refuses_the_rest_at_once():
    gate = AdmissionGate("svc", workers=1, queue_depth=2, queue_timeout_s=30.0)
    release = threading.Event()
    order, errors = [], []

    def worker(k):
        try:
            with gate.slot():
                order.append(k)
                release.wait(10)
        except Busy as exc:
            errors.append((k, str(exc)))

    threads = []
    for k in range(3):  # one runs, two wait
        t = threading.Thread(target=worker, args=(k,))
        t.start()
        threads.append(t)
        deadline = time.monotonic() + 5
        while gate.running + gate.waiting < k + 1 and time.monotonic() < deadline:
            time.sleep(0.005)
    assert (gate.running, gate.waiting) == (1, 2)
    t0 = time.monotonic()
    with pytest.raises(Busy, match="busy: svc .*queue depth 2"):
        with gate.slot():
            pass
    assert time.monotonic() - t0 < 0.1  # refused at once, not after the queue
    release.set()
    for t in threads:
        t.join(10)
    assert order == [0, 1, 2] and not errors  # first come, first served
    assert (gate.admitted, gate.refused) == (3, 1)
    assert gate.threads_needed == 4


def test_gate_queue_wait_is_bounded():
    gate = AdmissionGate("svc", workers=1, queue_depth=1, queue_timeout_s=0.2)
    hold, entered = threading.Event(), threading.Event()

    def holder():
        with gate.slot():
            entered.set()
            hold.wait(10)

    t = threading.Thread(target=holder)
    t.start()
    entered.wait(5)
    t0 = time.monotonic()
    with pytest.raises(Busy, match="waited 0.2 s"):
        with gate.slot():
            pass
    assert 0.15 < time.monotonic() - t0 < 2.0
    hold.set()
    t.join(5)
    with gate.slot() as waited:  # free again
        assert waited < 0.1


@pytest.mark.parametrize("kw", [{"workers": 0}, {"queue_depth": -1}, {"queue_timeout_s": 0}])
def test_gate_settings_are_checked(kw):
    with pytest.raises(ValueError):
        AdmissionGate("svc", **kw)


# --------------------------------------------------------------------------- inputs, callbacks
def test_duplicates_are_named():
    assert require_unique(["a", "b"], "bar_names") == ["a", "b"]
    with pytest.raises(ValueError, match=r"bar_names: \['a'\] given more than once"):
        require_unique(["a", "b", "a", "a"], "bar_names")


def test_callback_exception_is_answered_and_logged():
    logged = []
    logger = SimpleNamespace(error=logged.append)

    def broken(request, response):
        raise KeyError("boom")

    def busy(request, response):
        raise Busy("busy: try later")

    r = answer_errors(broken, logger, "svc")(None, SimpleNamespace(success=True, message=""))
    assert r.success is False and r.message == "internal error: KeyError: 'boom'"
    assert len(logged) == 1 and "svc failed" in logged[0] and "Traceback" in logged[0]
    r = answer_errors(busy, logger)(None, SimpleNamespace(success=True, message=""))
    assert r.success is False and r.message == "busy: try later" and len(logged) == 1
