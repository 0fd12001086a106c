"""One way to log: the program's lines on its streams, journal priorities under systemd, and
the one rate limit every door's refusals go through."""

from __future__ import annotations

import io
import logging
import os

import pytest

from maggie_hw import logs


def test_information_goes_to_stdout_problems_to_stderr_each_line_named_by_the_program():
    out, err = io.StringIO(), io.StringIO()
    logs.setup("maggied", info=out, problems=err)
    log = logging.getLogger("maggie_hw.service.test")
    log.info("ready")
    log.warning("warning: the journal's segment 3 is not closed\nit goes on")
    log.error("error: the state cannot be read", extra={"program": "maggied 9.9"})
    assert out.getvalue() == "maggied: ready\n"
    assert err.getvalue() == ("maggied: warning: the journal's segment 3 is not closed\n"
                              "maggied: it goes on\nmaggied 9.9: error: the state cannot be read\n")


def test_a_stream_the_journal_holds_gets_priorities_not_the_programs_name(tmp_path, monkeypatch):
    journal = (tmp_path / "journal").open("w")
    st = os.fstat(journal.fileno())
    monkeypatch.setenv("JOURNAL_STREAM", f"{st.st_dev}:{st.st_ino}")
    other = io.StringIO()                         # not a file: not the journal's
    logs.setup("maggied", info=other, problems=journal)
    log = logging.getLogger("maggie_hw.service.test")
    log.info("ready")
    log.warning("disk full: holding\nno skill starts")
    log.error("error: cannot write")
    log.critical("gone")
    journal.close()
    assert other.getvalue() == "maggied: ready\n"
    assert (tmp_path / "journal").read_text() == ("<4>disk full: holding\n<4>no skill starts\n"
                                                  "<3>error: cannot write\n<2>gone\n")


@pytest.mark.parametrize("said", ["", "12", "a:b", "1:2:3"])
def test_a_journal_stream_that_is_not_this_one_or_not_a_pair_is_no_journal(said, tmp_path, monkeypatch):
    monkeypatch.setenv("JOURNAL_STREAM", said)
    with (tmp_path / "f").open("w") as f:
        assert not logs.to_journal(f)
    assert logs.priority(logging.WARNING + 5) == 4 and logs.priority(logging.DEBUG - 5) == 7


def test_setup_again_replaces_its_own_handlers_and_keeps_others():
    mine = logging.NullHandler()
    package = logging.getLogger("maggie_hw")
    package.addHandler(mine)
    try:
        first, second = io.StringIO(), io.StringIO()
        logs.setup("maggie", info=first, problems=first)
        logs.setup("maggied", info=second, problems=second)
        logging.getLogger("maggie_hw.x").info("once")
        assert first.getvalue() == "" and second.getvalue() == "maggied: once\n"
        assert mine in package.handlers
    finally:
        package.removeHandler(mine)


def test_the_rate_limit_says_a_kind_once_a_period_with_the_count_left_unsaid():
    now = [0.0]
    limit = logs.RateLimit(repeat_s=60.0, now=lambda: now[0])
    assert limit.admit("slow client") == 0                 # the first at once
    assert limit.admit("bad request") == 0                 # another kind: its own
    assert [limit.admit("slow client") for _ in range(3)] == [None, None, None]
    now[0] = 59.9
    assert limit.admit("slow client") is None
    now[0] = 60.0
    more = limit.admit("slow client")
    assert more == 4 and limit.since(more) == " (and 4 more in the last 60 s)"
    assert limit.admit("bad request") == 0 and limit.since(0) == ""
