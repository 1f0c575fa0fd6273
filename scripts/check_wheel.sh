#!/usr/bin/env bash
# Packaging check (not part of the test suite: it installs the dependencies several times):
# build a wheel, install it into a clean venv of each interpreter outside the repository, and
# import jaxcath there, run `jaxcath --version` and a tiny sweep. Usage:
#   bash scripts/check_wheel.sh [python3.11 python3.12 python3.13]
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
WORK="$(mktemp -d -t jaxcath-wheel.XXXXXX)"
trap 'rm -rf "$WORK"' EXIT
"$ROOT/.venv/bin/python" -m pip wheel -q --no-deps -w "$WORK/dist" "$ROOT"
WHEEL="$(ls "$WORK"/dist/jaxcath-*.whl)"
echo "built $(basename "$WHEEL")"
for PY in "${@:-python3.11 python3.12 python3.13}"; do
  for py in $PY; do
    echo "---- $py ($($py --version 2>&1))"
    "$py" -m venv "$WORK/venv-$py"
    "$WORK/venv-$py/bin/python" -m pip install -q --disable-pip-version-check "$WHEEL" 2> >(grep -v "^WARNING: Location" >&2)
    (cd "$WORK" && "$WORK/venv-$py/bin/python" -c "import jaxcath, jax; print('import ok:', jaxcath.__file__, 'jax', jax.__version__)")
    (cd "$WORK" && "$WORK/venv-$py/bin/jaxcath" --version)
    (cd "$WORK" && "$WORK/venv-$py/bin/jaxcath" sweep design.only=vmif-10 aorta.spacing_mm=6 output.root="$WORK/out-$py" \
       output.progress=false output.figures=false | tail -2)
    rm -rf "$WORK/venv-$py"
  done
done
