"""One exception tree; a missing optional dependency names the install that adds it."""

from __future__ import annotations

import pytest

from trms_rt import errors


def test_every_error_is_a_trms_error_and_a_builtin():
    classes = [c for c in vars(errors).values() if isinstance(c, type) and issubclass(c, Exception)]
    assert errors.TrmsError in classes and len(classes) > 5
    for c in classes:
        assert issubclass(c, errors.TrmsError)
        assert c is errors.TrmsError or any(b.__module__ == "builtins" for b in c.__mro__[1:] if b is not object)


def test_a_missing_extra_names_the_install():
    with pytest.raises(errors.MissingExtra, match=r"pip install 'trms-rt\[report\]'") as exc:
        errors.require_extra("no_such_module_for_trms_rt", "report", "trms-rt report")
    assert isinstance(exc.value, ImportError) and "trms-rt report" in str(exc.value)
    errors.require_extra("json", "report", "anything")  # present: nothing raised


@pytest.mark.parametrize(
    ("module", "dist", "install"),
    [("e2e", "autosar-e2e", "pip install autosar-e2e"), ("can_remote.server", "python-can-remote", "trms-rt[hub]")],
)
def test_a_dependency_missing_at_run_time_is_named_with_its_install(module, dist, install, monkeypatch):
    """A venv without the dependencies: one line naming the package and the install, not 'this is a bug'."""
    import io

    from trms_rt import cli

    def missing(args, out, err):
        raise ModuleNotFoundError(f"No module named {module!r}", name=module)

    monkeypatch.setitem(cli.COMMANDS, "design", missing)
    err = io.StringIO()
    assert cli.main(["design"], out=io.StringIO(), err=err) == 2
    assert dist in err.getvalue() and install in err.getvalue() and "bug" not in err.getvalue()
    assert errors.missing_dependency_message("not_ours_at_all") is None


def test_a_module_missing_that_is_not_a_dependency_is_still_a_bug(monkeypatch):
    import io

    from trms_rt import cli

    def missing(args, out, err):
        raise ModuleNotFoundError("No module named 'trms_rt.gone'", name="trms_rt.gone")

    monkeypatch.setitem(cli.COMMANDS, "design", missing)
    err = io.StringIO()
    assert cli.main(["design"], out=io.StringIO(), err=err) == 2
    assert "this is a bug" in err.getvalue()


def test_hil_without_the_hub_extra_says_so_at_once(monkeypatch, shipped_config, shipped_config_path):
    """Without python-can-remote the hub process only timed out after 10 s; now the session refuses first."""
    import importlib.util
    import time

    from trms_rt.emulator.launcher import hil_session

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "can_remote" else real(name, *a))
    t0 = time.monotonic()
    with pytest.raises(errors.MissingExtra, match=r"trms-rt\[hub\]"), hil_session(shipped_config, shipped_config_path):
        pass
    assert time.monotonic() - t0 < 2.0
