"""``fluidbench serve --headless``: this machine's own Chromium runs the page.

Debian's ``chromium`` is driven through Playwright (from pip, which drives the installed
browser: nothing is downloaded), with WebGL2 on SwiftShader, a fresh profile and the
background network services off.  The page says what it does on its console in lines that
start with ``fluidbench:``; they are printed as they come, one a job, and the run ends when the
page's ``window.fluidbench.state`` says done or failed.
"""

from __future__ import annotations

import functools
import os
import subprocess
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fluidbench.errors import FluidbenchError, InputError, one_line

CHROMIUM = "/usr/bin/chromium"
#: WebGL2 through ANGLE on SwiftShader (no GPU needed), root-safe, and quiet on the network:
#: no updates, sync or background fetches of its own.
ARGS = ("--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--no-first-run")
PREFIX = "fluidbench: "
_FINISHED = "() => ['done', 'failed'].includes(window.fluidbench?.state?.phase)"
_POLL_MS = 1000


class PageError(FluidbenchError):
    """The page stopped before every row was stored: its reason, in one line."""


@dataclass(frozen=True)
class PageRun:
    """What the page reports at the end of a run."""

    device: str
    rows: int
    batches: int
    failed: int
    overhead_ms: float | None


def unavailable(chromium: str = CHROMIUM) -> str | None:
    """Why a headless run cannot work here (one line), or None when it can."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "Playwright is not installed (pip install playwright)"
    if not (Path(chromium).is_file() and os.access(chromium, os.X_OK)):
        return f"no Chromium at {chromium} (apt-get install chromium)"
    return _not_chromium(chromium)


@functools.cache
def _not_chromium(chromium: str) -> str | None:
    """Why the program at ``chromium`` is not a Chromium (its --version says), or None."""
    try:
        said = subprocess.run([chromium, "--version"], capture_output=True, text=True,
                              timeout=30).stdout.strip()
    except (OSError, subprocess.SubprocessError) as exc:
        return f"{chromium} --version failed ({one_line(str(exc))})"
    if "chrom" not in said.lower():
        first = said.splitlines()[0] if said else "nothing"
        return f"{chromium} is not Chromium (its --version says {first[:80]!r})"
    return None


def run(url: str, chromium: str = CHROMIUM, on_line: Callable[[str], None] = print,
        timeout_s: float | None = None, query: str = "autorun=1") -> PageRun:
    """Open ``url`` with ``query`` in headless Chromium and wait for the page to finish;
    :class:`PageError` when it fails, crashes, or has not finished after ``timeout_s``."""
    why = unavailable(chromium)
    if why is not None:
        raise InputError(f"--headless: {why}")
    from playwright.sync_api import Error as PlaywrightError
    from playwright.sync_api import TimeoutError as PlaywrightTimeout
    from playwright.sync_api import sync_playwright

    problems: list[str] = []
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    with tempfile.TemporaryDirectory(prefix="fluidbench-chromium-") as profile, \
            sync_playwright() as playwright:
        try:
            browser = playwright.chromium.launch_persistent_context(
                profile, executable_path=chromium, headless=True, args=list(ARGS))
        except PlaywrightError as exc:
            raise PageError(f"cannot start {chromium}: {_first_line(exc)}") from None
        try:
            page = browser.pages[0] if browser.pages else browser.new_page()
            page.on("console", lambda message: _console(message.text, on_line))
            page.on("pageerror", lambda error: problems.append(f"script error: {error}"))
            page.on("crash", lambda _: problems.append("the page crashed"))
            page.goto(f"{url}?{query}", timeout=60_000)
            while True:
                try:
                    page.wait_for_function(_FINISHED, timeout=_POLL_MS, polling=100)
                    break
                except PlaywrightTimeout:
                    pass
                if problems:
                    raise PageError(f"the page failed: {one_line(problems[0])}")
                if deadline is not None and time.monotonic() > deadline:
                    raise PageError(f"the page did not finish within {timeout_s:g} s")
            state: dict[str, Any] = page.evaluate("() => window.fluidbench.state")
        except PlaywrightError as exc:
            raise PageError(f"the headless page stopped: {_first_line(exc)}") from None
        finally:
            browser.close()
    if state["phase"] == "failed":
        raise PageError(f"the page failed: {one_line(str(state['error']))}")
    return PageRun(device=str(state["device"]), rows=int(state["rows"]),
                   batches=int(state["batches"]), failed=int(state["failed"]),
                   overhead_ms=state["overhead_ms"])


def _console(text: str, on_line: Callable[[str], None]) -> None:
    if text.startswith(PREFIX):
        on_line(one_line(text[len(PREFIX):]))


def _first_line(exc: BaseException) -> str:
    return one_line(next((s for s in str(exc).splitlines() if s.strip()), type(exc).__name__))
