"""The errors a solve raises, shared by every layer from the linear algebra up."""

from __future__ import annotations


class SolveError(RuntimeError):
    """A nonlinear solve, a factorisation or a continuation did not succeed.

    Attributes:
        reason: PETSc's converged reason of the failed solve (0 where none applies).
        iterations: the Newton iterations it took.
    """

    def __init__(self, message: str, reason: int = 0, iterations: int = 0):
        super().__init__(message)
        self.reason = reason
        self.iterations = iterations
