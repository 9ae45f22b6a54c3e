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
