"""The project's one exception type: the CLI turns it into one line and a non-zero exit."""


class QdError(Exception):
    """A user-facing error: bad input, a missing file, an incompatible run.

    The message must be one line that names the problem (and the file/key where known).
    """


class EngineCrash(QdError):
    """The ViZDoom process died mid-episode; the runner restarts the game and resumes."""
