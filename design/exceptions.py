"""Errors of the design toolchain (one family with ``mascore.errors``)."""

from __future__ import annotations

from mascore.errors import ConfigError, MasError, ScenarioError, WireError

__all__ = [
    "MasError", "ConfigError", "WireError", "ScenarioError", "AssumptionError",
    "RegulatorError", "InfeasibleError", "SolverError", "GainsError",
]


class GainsError(ConfigError):
    """A gains file is invalid or does not belong to the scenario (exit 2)."""


class AssumptionError(MasError, ValueError):
    """A standing assumption of the paper fails (controllability, spanning tree,
    eigenvalues of A0, observer condition).  Exit 3: the design cannot proceed."""

    exit_code = 3


class RegulatorError(AssumptionError):
    """The regulator equations X A0 = A X + B U, C0 = C X have no exact solution.

    ``residual`` is the least-squares residual (Frobenius norm)."""

    def __init__(self, msg: str, residual: float) -> None:
        self.residual = residual
        super().__init__(msg)


class InfeasibleError(MasError, ArithmeticError):
    """The LMIs are infeasible (or not strictly feasible) at these parameters.
    Exit 3.  ``status`` is the solver's status."""

    exit_code = 3

    def __init__(self, msg: str, status: str = "") -> None:
        self.status = status
        super().__init__(msg)


class SolverError(MasError, RuntimeError):
    """The solver failed for numerical reasons (no usable answer from any solver)."""

    exit_code = 3
