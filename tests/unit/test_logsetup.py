"""Diagnostics carry levels: plain lines for people, syslog priorities for journald."""

from __future__ import annotations

import io
import logging

from trms_rt.cli.logsetup import configure_logging


def test_plain_lines_outside_systemd(monkeypatch):
    monkeypatch.delenv("JOURNAL_STREAM", raising=False)
    err = io.StringIO()
    h = configure_logging(err)
    try:
        logging.getLogger("trms_rt.service.session").error("trms-rt: FAULT: %s", "node rebooted")
        logging.getLogger("trms_rt.x").debug("not shown at INFO")
        assert err.getvalue() == "trms-rt: FAULT: node rebooted\n"
    finally:
        logging.getLogger("trms_rt").removeHandler(h)


def test_journald_gets_a_priority_per_line(monkeypatch):
    monkeypatch.setenv("JOURNAL_STREAM", "8:12345")
    err = io.StringIO()
    h = configure_logging(err)
    try:
        log = logging.getLogger("trms_rt.service.session")
        log.error("FAULT: a\nsecond line")
        log.warning("resumed nothing")
        log.info("ready")
        assert err.getvalue().splitlines() == ["<3>FAULT: a", "<3>second line", "<4>resumed nothing", "<6>ready"]
    finally:
        logging.getLogger("trms_rt").removeHandler(h)


def test_one_handler_however_often_main_runs(monkeypatch):
    a, b = io.StringIO(), io.StringIO()
    configure_logging(a)
    h = configure_logging(b)
    try:
        logging.getLogger("trms_rt.t").warning("once")
        assert a.getvalue() == "" and b.getvalue() == "once\n"
    finally:
        logging.getLogger("trms_rt").removeHandler(h)
