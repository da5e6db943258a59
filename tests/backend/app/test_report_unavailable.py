"""Without the system's pango (WeasyPrint loads it when imported), a report request gets a
503 that says what to install, not a 500."""

from __future__ import annotations

import builtins
import sys
from typing import Any

import pytest

from backend.app.api.errors import DOMAIN_ERRORS
from backend.app.report import ReportUnavailableError, render_pdf


def test_a_missing_pango_is_a_503_that_says_what_to_install(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    real_import = builtins.__import__

    def no_pango(name: str, *args: Any, **kwargs: Any) -> Any:
        if name.startswith("weasyprint"):
            raise OSError("cannot load library 'libpango-1.0-0'")
        return real_import(name, *args, **kwargs)

    for mod in [m for m in sys.modules if m.startswith("weasyprint")]:
        monkeypatch.delitem(sys.modules, mod)
    monkeypatch.setattr(builtins, "__import__", no_pango)
    with pytest.raises(ReportUnavailableError, match=r"libpango-1\.0-0 and libpangoft2"):
        render_pdf("<html><body>x</body></html>")
    assert DOMAIN_ERRORS[ReportUnavailableError] == 503
