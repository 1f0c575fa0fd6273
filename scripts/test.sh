#!/usr/bin/env bash
# The test suite: set up .venv/ if needed, run the linter (ruff), then pytest. Extra arguments go to pytest.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
# the linter first (pyproject.toml's [tool.ruff]): CI enforces it as it enforces the tests
.venv/bin/ruff check --quiet jaxcath benchmarks tests examples
exec .venv/bin/python -m pytest "$@"
