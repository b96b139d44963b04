"""Fixtures shared by several test files."""

import pytest


@pytest.fixture
def interrupt_call(monkeypatch):
    """``interrupt_call(owner, name, n)``: the ``n``-th call (0-based) of ``owner.name`` (a module
    or an object) raises KeyboardInterrupt, as a Ctrl-C there would; the other calls go through."""

    def patch(owner, name: str, n: int):
        real, calls = getattr(owner, name), []

        def step(*a, **k):
            calls.append(1)
            if len(calls) == n + 1:
                raise KeyboardInterrupt
            return real(*a, **k)

        monkeypatch.setattr(owner, name, step)

    return patch
