"""The dashboard's tokens: one for operators (watch and command), one for viewers (watch).

Each is a file in the state directory, made once and kept over restarts, with the control
socket's group and mode: whoever may command the robot through the socket may read the
operator's token, nobody else. ``maggie console dashboard-url`` prints the page's address
with one of them. A token file that is not a token (empty after a crash while it was made,
edited by hand) is made anew, with a line on stderr: the old address stops working, which is
what an operator who suspects a leaked token wants anyway (remove the file, restart).

The CSRF token the page sends with every command is derived from the session's token
(an HMAC), so it needs no state of its own and a page of one token cannot command with
another's.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import os
import re
import secrets
from dataclasses import dataclass
from pathlib import Path

from maggie_hw.errors import StateAccessError
from maggie_hw.storage import FULL, atomic_write_bytes, read_bounded

logger = logging.getLogger(__name__)

OPERATOR, VIEWER = "operator", "viewer"
FILES = {OPERATOR: "dashboard.token", VIEWER: "dashboard-viewer.token"}
TOKEN = re.compile(r"[A-Za-z0-9_-]{32,128}")


@dataclass(frozen=True)
class Tokens:
    operator: str
    viewer: str

    def role(self, token: str | None) -> str | None:
        """OPERATOR, VIEWER, or None for no token or a wrong one (compared in constant time)."""
        if not token:
            return None
        for role, known in ((OPERATOR, self.operator), (VIEWER, self.viewer)):
            if hmac.compare_digest(token.encode(), known.encode()):
                return role
        return None

    @staticmethod
    def csrf(token: str) -> str:
        return hmac.new(token.encode(), b"maggie-hw dashboard csrf", hashlib.sha256).hexdigest()

    @classmethod
    def csrf_holds(cls, token: str, given: str) -> bool:
        """Whether ``given`` is the CSRF token of ``token``'s session (in constant time)."""
        return hmac.compare_digest(given.encode(), cls.csrf(token).encode())


def bearer(authorization: str) -> str | None:
    """The token of an ``Authorization: Bearer T`` header (None without one)."""
    return authorization[7:].strip() if authorization.startswith("Bearer ") else None


def load_or_make(state_dir: Path, like: Path) -> Tokens:
    """The tokens of ``state_dir``, made with ``like``'s group and mode (the control socket's)
    where they are missing or not tokens."""
    st = os.stat(like)
    return Tokens(**{role: _token(state_dir / name, st.st_gid, st.st_mode & 0o660)
                     for role, name in FILES.items()})


def _keep_private(path: Path, mode: int) -> None:
    """A token file readable beyond ``mode`` (set to 0644 by hand, restored from a backup)
    is narrowed to it, with a line: anyone who could read it could command the robot."""
    now = os.stat(path).st_mode & 0o777
    if now & ~mode:
        try:
            os.chmod(path, mode)
        except OSError as exc:
            raise StateAccessError(f"{path}: readable by others (mode {now:04o}) and cannot be "
                                   f"narrowed to {mode:04o}: {exc.strerror}") from None
        logger.warning(f"{path}: was mode {now:04o}, readable beyond {mode:04o}; narrowed to it")


def _token(path: Path, gid: int, mode: int) -> str:
    # a FIFO or a device in its place is refused at once, not waited on
    text = read_bounded(path, 1024, "a dashboard token").decode("ascii", "replace").strip() \
        if os.path.lexists(path) else None
    if text is not None and TOKEN.fullmatch(text):
        _keep_private(path, mode)
        return text
    if text is not None:
        logger.warning(f"{path}: not a token; a new one is made (the old address no longer works)")
    token = secrets.token_urlsafe(32)
    try:
        atomic_write_bytes(path, (token + "\n").encode(), mode=mode, gid=gid)
    except OSError as exc:
        raise StateAccessError(f"{path}: cannot write the dashboard's token: {exc.strerror}",
                               disk_full=exc.errno in FULL) from None
    return token
