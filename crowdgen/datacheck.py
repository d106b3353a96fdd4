"""Whether a shipped or cached data file can be used, and saying so loudly when not.

Every data file that depends on the face model (priors, similarity reference, CG
calibration, default edits, landmarks) has a check that returns a :class:`DataCheck`.
A file that cannot be used is reported with :func:`warn_unusable`: a
:class:`DataWarning` naming the file, why and the fix, which the CLI prints on stderr
(``crowdgen: warning: …``). Results, ``build.json`` and ``report.md`` carry the same
checks (:meth:`DataCheck.to_dict`), and ``crowdgen doctor`` lists them all.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass


class DataWarning(UserWarning):
    """A shipped or cached data file cannot be used; what depends on it runs without it."""


@dataclass(frozen=True)
class DataCheck:
    """The state of one data file: usable, or the problem and its fix."""

    name: str            # what the file is, e.g. "impression priors"
    path: str
    ok: bool
    problem: str = ""    # why it cannot be used (empty when ok)
    fix: str = ""        # the command or step that makes it usable
    effect: str = ""     # what runs differently without it

    def message(self) -> str:
        if self.ok:
            return f"{self.name}: ok ({self.path})"
        text = f"{self.path}: {self.name} cannot be used: {self.problem}"
        if self.effect:
            text += f"; {self.effect}"
        if self.fix:
            text += f" (fix: {self.fix})"
        return text

    def to_dict(self) -> dict:
        out = {"name": self.name, "path": self.path, "ok": self.ok}
        if not self.ok:
            out.update(problem=self.problem, fix=self.fix, effect=self.effect)
        return out


def warn_unusable(checks) -> list[DataCheck]:
    """Emit a :class:`DataWarning` for every check that failed; returns those checks."""
    bad = [c for c in checks if not c.ok]
    for check in bad:
        warnings.warn(DataWarning(check.message()), stacklevel=2)
    return bad


__all__ = ["DataCheck", "DataWarning", "warn_unusable"]
