"""Benchmark: the default sweep and the three-actuator sweep on an accelerator (issue 14).

Run on a machine with a GPU and a CUDA jaxlib (``pip install -U "jax[cuda12]"`` into
``.venv/``), from the repository root:

    .venv/bin/python benchmarks/gpu.py [--cases default,sweep3] [key=value ...]

It prints the machine header (nvidia-smi's GPUs, JAX's backend and devices), then the same
cases as ``benchmarks/large.py`` (each a ``jaxcath sweep`` child process; the stage split from
its manifest). On a CPU-only machine it says so and runs them on the CPU, so the script itself
is checked anywhere. The solver's chunk size suits a CPU (256 lanes); on a GPU pass
``fit.chunk_size=8192`` (or larger) as well, since one call then fills the device.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import large  # noqa: E402  (the sibling benchmark: same cases, same report)


def main(argv: list[str]) -> int:
    import jax

    cases = ["default", "sweep3"]
    rest = []
    for a in argv:
        if a.startswith("--cases="):
            cases = a.split("=", 1)[1].split(",")
        else:
            rest.append(a)
    large.header()  # the machine, nvidia-smi's GPUs and JAX's backend and devices
    if jax.default_backend() == "cpu":
        print("no accelerator here: the cases run on the CPU (compare them with benchmarks/large.py)")
    for case in cases:
        with tempfile.TemporaryDirectory() as tmp:
            if case == "default":
                large.case_default(Path(tmp), rest)
            elif case == "sweep3":
                large.case_sweep3(Path(tmp), rest)
            else:
                print(f"unknown case {case!r}: default or sweep3")
                return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
