"""The viewer's errors: a folder or file it cannot show, and a viewer that is not installed."""

from __future__ import annotations

from pathlib import Path

#: What to run when the viewer's packages are missing.
INSTALL_HINT = 'pip install "simify[view]"'


class ViewError(ValueError):
    """A folder or file that cannot be shown; the message names the file and the reason.

    Attributes:
        file: The offending file or folder.
        reason: What is wrong with it.
    """

    def __init__(self, file: str | Path, reason: str):
        self.file = str(file)
        self.reason = reason
        super().__init__(f"{self.file}: {reason}")


class ViewerMissing(ImportError):
    """The optional viewer (rerun-sdk) is not installed."""

    def __init__(self, cause: str = ""):
        detail = f" ({cause})" if cause else ""
        super().__init__(f"the 3D viewer is not installed{detail}: {INSTALL_HINT}")
