"""Errors that the ``quadsim`` command reports as one line with exit code 2."""


class QuadsimError(Exception):
    """A user-facing error: the message says what went wrong and what to do."""


class ModelError(QuadsimError):
    """The MJCF is missing something quadsim needs, or is inconsistent."""


class TrimError(QuadsimError):
    """No hover equilibrium exists for the given parameters."""


class InfeasibleError(QuadsimError):
    """A controller cannot meet its constraints (e.g. the steady state needs more thrust than allowed).

    The runner ends the run with status ``infeasible`` instead of flying on into the ground.
    """
