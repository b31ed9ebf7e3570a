"""The one error type for bad input: a file (or folder) and what is wrong with it, on one line."""

from __future__ import annotations

from pathlib import Path


class VoxelTrackError(ValueError):
    """Bad input. ``str(error)`` is one line, ``"<path>: <problem>"``, fit to show a user as it is.

    ``path`` is the file or folder at fault (as given, so messages name it the way the user does), ``problem``
    says what is wrong and, where there is a short list of valid choices, names them.
    """

    def __init__(self, path: str | Path, problem: str) -> None:
        self.path = Path(path)
        # One line, always: a message that spans lines breaks the CLI's and the web app's error display.
        self.problem = " ".join(str(problem).split())
        super().__init__(f"{self.path}: {self.problem}")

    def __reduce__(self):  # keep pickling (multiprocessing, job queues) working with the two-argument init
        return (type(self), (self.path, self.problem))
