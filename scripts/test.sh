#!/usr/bin/env bash
# The test suite: set up .venv/ if needed, run the static checks (ruff check, ruff format --check,
# basedpyright on jaxcath/), then pytest. Extra arguments go to pytest in one process instead of
# the two groups below, e.g. `bash scripts/test.sh -m "not slow"`: the fast subset
# (docs/testing.md; the `slow` marker is registered in pyproject.toml).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
# Headless Chromium for the report's browser test (Debian's chromium; optional: without it that
# test skips with a reason). Installed only as root with apt-get, never fatal.
if ! command -v chromium >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
  echo "setup: installing chromium (headless, for the report's browser test)"
  { apt-get install -y -qq chromium || { apt-get update -qq && apt-get install -y -qq chromium; }; } >/dev/null 2>&1 \
    || echo "setup: could not install chromium; the browser test will be skipped"
fi
# The static checks first, each ending the run with one line saying how to fix it: CI enforces
# them as it enforces the tests. Lint and formatting: pyproject.toml's [tool.ruff], the whole
# repository (.gitignore'd paths skipped); types: [tool.basedpyright], jaxcath/ only (~30 s).
echo "test: ruff check, ruff format --check, basedpyright (jaxcath/), then pytest"
.venv/bin/ruff check --quiet . \
  || { echo "test: ruff check failed (above); fix those lines (many: .venv/bin/ruff check --fix .)" >&2; exit 1; }
.venv/bin/ruff format --check --quiet . \
  || { echo "test: the files above are not formatted; run: .venv/bin/ruff format ." >&2; exit 1; }
.venv/bin/basedpyright \
  || { echo "test: basedpyright found type errors in jaxcath/ (above); fix the types, or where a stub is wrong: # pyright: ignore[rule] with the reason" >&2; exit 1; }
if [ "$#" -gt 0 ]; then
    exec .venv/bin/python -m pytest "$@"
fi
# Two pytest processes side by side. Why: the gradient tests compile many large programs, and
# one process holding every program of the suite ran out of memory mappings (LLVM "Unable to
# allocate section memory", vm.max_map_count); and most of their time is single-threaded
# compilation, so on 2 cores the two groups overlap well. The streaming and notebook tests join
# them: they mostly wait on child processes (resumed sweeps, Dask workers, a kernel), which
# balances the two groups' wall times. The mechanics' tests (the rod, the wall's field and
# contact, compile-heavy too) run in a third process after the first group: in the first group
# they took it past the memory mappings again (a segfault inside XLA's compile).
GRADIENT_TESTS=(tests/test_implicit.py tests/test_sensitivity.py tests/test_optimize.py tests/test_streaming.py
                tests/test_notebook.py)
MECHANICS_TESTS=(tests/test_rod.py tests/test_rod_wall.py tests/test_contact.py tests/test_spline_field.py
                 tests/test_mechanics_stage.py)
log="$(mktemp -t jaxcath-gradient-tests.XXXXXX)"
trap 'rm -f "$log"' EXIT
.venv/bin/python -m pytest -p no:cacheprovider "${GRADIENT_TESTS[@]}" >"$log" 2>&1 &
grad_pid=$!
rc=0
.venv/bin/python -m pytest "${GRADIENT_TESTS[@]/#/--ignore=}" "${MECHANICS_TESTS[@]/#/--ignore=}" tests || rc=$?
echo "---- third group (${MECHANICS_TESTS[*]}) ----"
.venv/bin/python -m pytest -p no:cacheprovider "${MECHANICS_TESTS[@]}" || rc=$?
grad_rc=0
wait "$grad_pid" || grad_rc=$?
echo "---- second group (${GRADIENT_TESTS[*]}) ----"
cat "$log"
[ "$rc" -ne 0 ] && exit "$rc"
exit "$grad_rc"
