"""The service's tokens: the operator's from an owner-only file, one per cell, compared in constant time.

The operator token (``--token-file``) reaches every endpoint; a cell's token (returned once by
``POST /cells``) reaches that cell only. Cell tokens are kept as SHA-256 digests, never in clear.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
from pathlib import Path

from binpick.errors import BinPickError

MIN_TOKEN_CHARS = 16  # (ours) shorter tokens are refused at start-up


class TokenFileError(BinPickError):
    """A token file that is missing, readable by others, or holds no usable token."""


def read_token_file(path: str | Path) -> str:
    """The token in ``path``; refuse a missing file, one that group or others may read or write,
    one owned by another user, and a token shorter than :data:`MIN_TOKEN_CHARS` characters."""
    p = Path(path)
    hint = (f"create it with: umask 077; python -c \"import secrets; print(secrets.token_urlsafe(32))\" "
            f"> {p.name}")
    try:
        st = p.stat()
    except FileNotFoundError:
        raise TokenFileError(f"token file {p} not found: {hint}") from None
    if not stat.S_ISREG(st.st_mode):
        raise TokenFileError(f"token file {p} is not a regular file")
    if st.st_mode & 0o077:
        raise TokenFileError(f"token file {p} is readable or writable by others (mode "
                             f"{stat.S_IMODE(st.st_mode):03o}): run 'chmod 600 {p}'")
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        raise TokenFileError(f"token file {p} belongs to another user (uid {st.st_uid})")
    token = p.read_text(encoding="utf-8", errors="replace").strip()
    if len(token) < MIN_TOKEN_CHARS or any(c.isspace() for c in token):
        raise TokenFileError(f"token file {p} must hold one token of at least {MIN_TOKEN_CHARS} characters "
                             f"without spaces ({hint})")
    return token


def new_token() -> str:
    """A fresh random token (256 bits)."""
    return secrets.token_urlsafe(32)


def new_cell_id() -> str:
    """A random, unguessable cell id (128 bits, URL-safe)."""
    return "c" + secrets.token_hex(16)


def digest(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8", errors="replace")).hexdigest()


def same_token(given: str, expected: str) -> bool:
    """Constant-time comparison of two tokens."""
    return hmac.compare_digest(given.encode("utf-8", errors="replace"), expected.encode("utf-8"))


def same_digest(given: str, expected_digest: str) -> bool:
    """Constant-time check of ``given`` against a stored SHA-256 digest."""
    return hmac.compare_digest(digest(given), expected_digest)


def plain_http_warning(host: str) -> str | None:
    """The warning for serving plain HTTP on ``host``, or None when it is a loopback address (the
    tokens then never leave the machine)."""
    import ipaddress

    if host == "localhost":
        return None
    try:
        if ipaddress.ip_address(host).is_loopback:
            return None
    except ValueError:
        pass
    return (f"serving plain HTTP on {host}: bearer tokens and frames cross the network readable by anyone on "
            "it; give --ssl-certfile and --ssl-keyfile (or put a TLS proxy in front)")
