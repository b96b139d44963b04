"""Fixtures shared by several test files."""

import pytest


@pytest.fixture
def interrupt_call(monkeypatch):
    """``interrupt_call(module, name, n)``: the ``n``-th call (0-based) of ``module.name`` raises
    KeyboardInterrupt, as a Ctrl-C there would; the other calls go through."""

    def patch(module, name: str, n: int):
        real, calls = getattr(module, name), []

        def step(*a, **k):
            calls.append(1)
            if len(calls) == n + 1:
                raise KeyboardInterrupt
            return real(*a, **k)

        monkeypatch.setattr(module, name, step)

    return patch
