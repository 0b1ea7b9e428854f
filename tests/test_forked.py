"""Pieces of work done at once in forked processes: the same results as one after the other, their errors raised
here, and no child left behind."""

from __future__ import annotations

import os
import time

import pytest

from aac_torch import forked

FORKS = forked.usable_processes(2) > 1
needs_fork = pytest.mark.skipif(not FORKS, reason="fork is used on Linux with two or more cores")


def _gone(pid: int) -> bool:
    """The process ``pid`` has ended and been reaped (no zombie)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def _noting_pid(folder, then=lambda: None):
    def piece():
        (folder / str(os.getpid())).touch()
        return then()
    return piece


def _children(folder) -> list[int]:
    return [int(path.name) for path in folder.iterdir() if int(path.name) != os.getpid()]


@pytest.mark.parametrize("processes", [1, 2, 3])
def test_the_results_are_those_of_the_pieces_in_their_order(processes, tmp_path):
    pieces = [_noting_pid(tmp_path, lambda k=k: (k, k * k)) for k in range(7)]
    assert forked.at_once(pieces, processes) == [(k, k * k) for k in range(7)]
    assert len(_children(tmp_path)) == min(processes, forked.usable_processes(processes)) - 1
    assert all(_gone(pid) for pid in _children(tmp_path))


@needs_fork
def test_the_pieces_share_the_processes_round_robin():
    pids = forked.at_once([os.getpid for _ in range(4)], 2)
    assert pids[0] == pids[2] == os.getpid() and pids[1] == pids[3] != os.getpid()


@needs_fork
def test_a_child_s_exception_is_raised_here_with_its_type_and_message(tmp_path):
    def failing():
        raise ValueError("output.figure_format: no such format")

    with pytest.raises(ValueError, match="no such format"):
        forked.at_once([lambda: 1, _noting_pid(tmp_path, failing)], 2)
    assert len(_children(tmp_path)) == 1 and all(_gone(pid) for pid in _children(tmp_path))


@needs_fork
def test_an_exception_that_does_not_pickle_comes_back_as_its_text():
    class Local(Exception):  # a local class does not pickle
        pass

    def failing():
        raise Local("a local failure")

    with pytest.raises(RuntimeError, match="Local: a local failure"):
        forked.at_once([lambda: 1, failing], 2)


@needs_fork
def test_an_exception_here_ends_the_children_at_once(tmp_path):
    def failing():
        while not _children(tmp_path):  # the child has started
            time.sleep(0.01)
        raise KeyboardInterrupt

    started = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        forked.at_once([failing, _noting_pid(tmp_path, lambda: time.sleep(30))], 2)
    assert time.perf_counter() - started < 10 and all(_gone(pid) for pid in _children(tmp_path))


def test_one_process_or_one_piece_forks_nothing():
    assert forked.at_once([os.getpid], 4) == [os.getpid()]
    assert forked.at_once([os.getpid, os.getpid], 1) == [os.getpid()] * 2
    assert forked.usable_processes(1) == 1


@needs_fork
def test_a_prepared_process_works_on_what_it_had_at_the_fork_and_the_payload(tmp_path):
    seen = {"at the fork": 1}
    with forked.Prepared(lambda: (tmp_path / "prepared").touch(),
                         lambda extra: (os.getpid(), seen["at the fork"], extra)) as prepared:
        seen["at the fork"] = 2  # after the fork: the child keeps its own copy
        pid, value, extra = prepared.result([3, 4])
    assert pid != os.getpid() and value == 1 and extra == [3, 4] and (tmp_path / "prepared").exists()
    assert _gone(pid)


@needs_fork
@pytest.mark.parametrize("where", ["prepare", "work"])
def test_a_prepared_process_s_exception_is_raised_by_result(where):
    def failing(*args):
        raise ValueError(f"failed in {where}")

    prepared = forked.Prepared(failing if where == "prepare" else lambda: None,
                               failing if where == "work" else lambda: None)
    with pytest.raises(ValueError, match=f"failed in {where}") as raised:
        prepared.result()
    assert any("in a forked process" in note for note in getattr(raised.value, "__notes__", ["in a forked process"]))


@needs_fork
def test_a_prepared_process_not_used_is_ended_by_close(tmp_path):
    prepared = forked.Prepared(_noting_pid(tmp_path), lambda: None)
    while not _children(tmp_path):
        time.sleep(0.01)
    prepared.close()
    prepared.close()  # twice is harmless
    assert all(_gone(pid) for pid in _children(tmp_path))


def _waited_for(path, timeout_s: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


@needs_fork
def test_a_started_prepared_process_works_while_this_one_goes_on(tmp_path):
    """start returns with the work under way (the run writes its files meanwhile); result then waits for it."""
    def work(name):
        (tmp_path / "working").touch()
        return name, _waited_for(tmp_path / "written")  # what this process does meanwhile

    with forked.Prepared(lambda: None, work) as prepared:
        prepared.start("figures")
        assert _waited_for(tmp_path / "working")  # before result is called
        (tmp_path / "written").touch()
        assert prepared.result() == ("figures", True)


def test_a_prepared_process_takes_one_payload_once(monkeypatch):
    with forked.Prepared(lambda: None, lambda *payload: payload) as prepared:
        prepared.start(1)
        with pytest.raises(RuntimeError, match="started already"):
            prepared.start(2)
        with pytest.raises(RuntimeError, match="payload went to start"):
            prepared.result(2)
        assert prepared.result() == (1,)


@needs_fork
def test_close_stops_a_process_at_work_in_time_to_remove_the_file_it_was_writing(tmp_path):
    """An error or a Ctrl-C while the run writes its files ends the figures' process in the middle of a figure: its
    temporary file goes with it (records.write_whole), as for a process stopped by at_once."""
    from aac_torch.outputs.records import write_whole

    def slow_write(temporary):
        temporary.write_bytes(b"half a figure")
        (tmp_path / "writing").touch()
        time.sleep(30)

    prepared = forked.Prepared(lambda: None, lambda: write_whole(tmp_path / "figure.png", slow_write))
    pid = prepared.pid
    prepared.start()
    assert _waited_for(tmp_path / "writing")
    started = time.monotonic()
    prepared.close()
    assert time.monotonic() - started < 5 and _gone(pid)
    assert sorted(path.name for path in tmp_path.iterdir()) == ["writing"]


def test_without_fork_a_prepared_piece_runs_here(monkeypatch):
    monkeypatch.setattr(forked, "usable_processes", lambda wanted: 1)
    prepared = forked.Prepared(lambda: pytest.fail("nothing to prepare ahead"), lambda x: (os.getpid(), x))
    assert prepared.result(5) == (os.getpid(), 5)


@needs_fork
def test_a_child_stopped_while_it_reports_its_error_ends_there_and_runs_none_of_the_parent_s_code(tmp_path):
    """Before, the parent's stop (a KeyboardInterrupt) while the child pickled its own exception got out of the
    child's work into the code after the fork, the parent's: aac-figures printed "interrupted" for a figure's error."""
    parent = os.getpid()

    class SlowToPickle(Exception):
        def __reduce__(self):  # the child reports its error: the parent fails meanwhile, and stops the child
            (tmp_path / "reporting").touch()
            time.sleep(30)
            return super().__reduce__()

    def failing_here():
        while not (tmp_path / "reporting").exists():
            time.sleep(0.01)
        raise ValueError("failed here")

    def failing_there():
        raise SlowToPickle("failed there")

    try:
        with pytest.raises(ValueError, match="failed here"):
            forked.at_once([failing_here, failing_there], 2)
    finally:
        if os.getpid() != parent:  # the child got out of at_once, into what the parent does next
            (tmp_path / "the child ran on").touch()
            os._exit(0)
    assert not (tmp_path / "the child ran on").exists()
