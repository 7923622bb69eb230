import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import fuzzlib  # noqa: E402


def pytest_terminal_summary(terminalreporter):
    """How many generated inputs the fuzz tests fed to the parsers in this run."""
    if fuzzlib.COUNT:
        parts = ", ".join(f"{k} {v}" for k, v in sorted(fuzzlib.COUNT.items()))
        terminalreporter.write_line(f"fuzz: {sum(fuzzlib.COUNT.values())} generated inputs "
                                    f"({parts})")
