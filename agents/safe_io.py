"""Safe input and output: what a run dir or a user gives is read within limits (text and YAML with
no anchors or aliases, JSON of bounded size and nesting, zip archives of bounded inflated size; one-line
errors), and what the project writes or prints has the passwords of URLs masked (:func:`redact_url`)."""

from __future__ import annotations

import functools
import json
import os
import re
import tempfile
import zipfile
from pathlib import Path
from typing import Any

#: Limits of the YAML and JSON a run dir or a user gives: size [bytes] and nesting (a config is a
#: few kB and 6 levels deep; a selector.json 100 kB).
MAX_TEXT_BYTES = 1 << 20


MAX_SELECTOR_BYTES = 64 << 20


#: A run's result files (comparison.json with every episode, train_summary.json).
MAX_RESULT_BYTES = 256 << 20


MAX_NESTING = 64


#: The most the entries of a model zip / an observation-statistics ``.npz`` may inflate to [bytes]
#: (the shipped ones: 160 kB and 2 kB).
MAX_MODEL_BYTES = 200 << 20


MAX_NORMALIZER_BYTES = 1 << 20


class LimitError(ValueError):
    """Input past a limit of the safe readers: too large, nested too deeply, or a YAML alias."""


def _one_line(e: BaseException | str) -> str:
    return " ".join(str(e).split())


def read_text_limited(path: str | os.PathLike, max_bytes: int = MAX_TEXT_BYTES) -> str:
    """The UTF-8 text of a regular file of at most ``max_bytes``; ValueError naming the file otherwise
    (a device such as /dev/zero, a FIFO or a directory is refused before it is read)."""
    p = Path(path)
    try:
        if not p.is_file():
            raise ValueError(f"{path} is not a regular file" if p.exists() else f"{path} does not exist")
        with open(p, "rb") as f:
            raw = f.read(max_bytes + 1)
        if len(raw) > max_bytes:
            raise LimitError(f"{path} is larger than {max_bytes} bytes, the most it may be")
        return raw.decode("utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"cannot read {path}: {_one_line(e)}") from None


@functools.lru_cache(maxsize=None)
def _limited_yaml_loader() -> type:
    import yaml

    class LimitedLoader(yaml.SafeLoader):
        """SafeLoader without anchors and aliases (whose expansion turns a 2 kB file into gigabytes)
        and with at most ``max_depth`` levels of nesting (deeper ones overflow the stack)."""

        max_depth = MAX_NESTING
        _depth = 0

        def compose_node(self, parent, index):
            event = self.peek_event()
            at = f"(line {event.start_mark.line + 1}, column {event.start_mark.column + 1})"
            if isinstance(event, yaml.AliasEvent) or getattr(event, "anchor", None) is not None:
                raise LimitError(f"anchors and aliases (&name, *name, <<: *name) are not allowed; write the values out {at}")
            if self._depth >= self.max_depth:
                raise LimitError(f"nested more than {self.max_depth} levels deep {at}")
            self._depth += 1
            try:
                return super().compose_node(parent, index)
            finally:
                self._depth -= 1

    return LimitedLoader


def load_yaml(text: str, where: str, max_depth: int = MAX_NESTING) -> Any:
    """Parse YAML ``text`` (from ``where``: a file or a flag) as plain data: the one YAML reader of run
    dirs' and users' YAML. No tags (SafeLoader), no anchors or aliases, at most ``max_depth`` levels,
    at most :data:`MAX_TEXT_BYTES`; ValueError naming ``where`` in one line otherwise."""
    import yaml

    if len(text) > MAX_TEXT_BYTES:
        raise LimitError(f"{where} is larger than {MAX_TEXT_BYTES} bytes, the most it may be")
    loader = _limited_yaml_loader()(text)
    loader.max_depth = max_depth
    try:
        return loader.get_single_data()
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        msg = "; ".join(x for x in (getattr(e, "context", None), getattr(e, "problem", None)) if x) or str(e)
        at = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        raise ValueError(f"cannot parse {where}: {_one_line(msg)}{at}") from None
    except LimitError as e:
        raise LimitError(f"cannot parse {where}: {e}") from None
    except RecursionError:
        raise LimitError(f"cannot parse {where}: nested too deeply (at most {max_depth} levels)") from None
    finally:
        loader.dispose()


def read_yaml(path: str | os.PathLike, max_bytes: int = MAX_TEXT_BYTES, max_depth: int = MAX_NESTING) -> Any:
    """:func:`load_yaml` of a file (:func:`read_text_limited`)."""
    return load_yaml(read_text_limited(path, max_bytes), str(path), max_depth)


def _json_depth(text: str, limit: int) -> int:
    """The bracket nesting of JSON ``text`` (strings skipped), counted up to ``limit + 1``."""
    depth = deepest = 0
    for tok in re.finditer(r'"(?:[^"\\]|\\.)*"|[\[\]{}]', text):
        c = tok.group()
        if c in "[{":
            depth += 1
            if depth > deepest:
                deepest = depth
                if deepest > limit:
                    break
        elif c in "]}":
            depth -= 1
    return deepest


def parse_json_limited(text: str, where: str, max_depth: int = MAX_NESTING) -> Any:
    """``json.loads`` of ``text`` (from ``where``) with at most ``max_depth`` levels of nesting;
    ValueError naming ``where`` in one line otherwise."""
    if _json_depth(text, max_depth) > max_depth:
        raise LimitError(f"cannot parse {where}: nested more than {max_depth} levels deep")
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"cannot parse {where}: {e}") from None
    except RecursionError:
        raise LimitError(f"cannot parse {where}: nested too deeply (at most {max_depth} levels)") from None


def read_json_limited(path: str | os.PathLike, max_bytes: int = MAX_TEXT_BYTES, max_depth: int = MAX_NESTING) -> Any:
    """:func:`parse_json_limited` of a file of at most ``max_bytes`` (:func:`read_text_limited`)."""
    return parse_json_limited(read_text_limited(path, max_bytes), str(path), max_depth)


def check_zip_size(path: str | os.PathLike, max_bytes: int, what: str) -> None:
    """ValueError naming ``path`` if its zip entries inflate to more than ``max_bytes`` in all (read
    from the zip's directory, before anything is inflated)."""
    try:
        with zipfile.ZipFile(path) as zf:
            total = sum(i.file_size for i in zf.infolist())
    except (zipfile.BadZipFile, OSError, EOFError) as e:
        raise ValueError(f"{path} is not {what}: {type(e).__name__}: {e}") from None
    if total > max_bytes:
        raise LimitError(f"{path}: its entries inflate to {total} bytes, more than the {max_bytes} bytes {what} may hold")


def _redact_token(tok: str) -> str:
    """One whitespace-free token with the password of a URL in it masked (see :func:`redact_url`)."""
    if tok.lower().startswith("password="):  # a libpq key=value connection string
        return "password=***"
    at = tok.rfind("@")
    if at < 0:
        return tok
    head = tok[:at]
    # The user info starts after the scheme's "//" (or, in a malformed URL, its first "/").
    start = head.find("//")
    start = start + 2 if start >= 0 else head.find("/") + 1
    colon = head.find(":", start)
    if colon < 0:
        return tok  # no password (user@host, or a path with an "@")
    return tok[: colon + 1] + "***" + tok[at:]


def redact_url(text: Any) -> str:
    """``text`` (a URL, a command-line argument, a message) with the password of every URL in it
    masked: ``postgresql+psycopg://user:***@host/db``, also in a malformed URL
    (``postgresql+psycopg//user:***@host/db``) or a ``--storage=URL`` argument. The one redaction
    of everything the project writes or prints: command files, logs, messages, trials.csv."""
    text = str(text)
    flag, _, value = text.partition("=") if text.startswith("--") else ("", "", text)
    try:  # a whole URL (an argument, a setting), whatever its password holds
        from sqlalchemy.engine import make_url

        u = make_url(value)
        if u.password is not None:
            text = flag + _ + u.render_as_string(hide_password=True)
    except Exception:  # noqa: BLE001 - not one URL
        pass
    # Then each word: a malformed URL, a URL in a message, an "@" in a password.
    return re.sub(r"\S+", lambda m: _redact_token(m.group()), text)


# ---------------------------------------------------------------------------------------------
# Output paths, checked before any work
# ---------------------------------------------------------------------------------------------
def check_out_dir(path: str | os.PathLike, what: str = "--out") -> Path:
    """``path`` as an output directory, checked before any work: ValueError naming it if it exists
    and is not a directory, or if no directory can be made there (a parent that is a file, read-only
    or a pseudo file system such as /proc). Nothing is left behind."""
    p = Path(path)
    try:  # a name the OS refuses to look up (a component over NAME_MAX bytes, ...) is the user's input too
        if p.exists() and not p.is_dir():
            raise ValueError(f"{what} {path} exists and is not a directory")
        if p.is_symlink() and not p.exists():
            raise ValueError(f"{what} {path} is a broken symbolic link (or a loop of them)")
        anc = p
        while not anc.exists() and anc != anc.parent:  # the nearest existing ancestor
            anc = anc.parent
    except OSError as e:
        raise ValueError(f"{what} {path}: not a usable path ({e.strerror or e})") from None
    if not anc.is_dir():
        raise ValueError(f"{what} {path}: {anc} is not a directory")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".tether-probe-", dir=anc))
    except OSError as e:
        raise ValueError(f"{what} {path}: cannot create a directory in {anc} ({e.strerror or e})") from None
    return p


def check_out_file(path: str | os.PathLike, what: str = "--out") -> Path:
    """``path`` as an output file, checked before any work: ValueError naming it if it exists and is
    not a regular file (a directory, a device), or if its directory cannot be made (:func:`check_out_dir`)."""
    p = Path(path)
    try:
        if p.exists() and not p.is_file():
            raise ValueError(f"{what} {path} exists and is not a regular file (a file is written there)")
    except OSError as e:
        raise ValueError(f"{what} {path}: not a usable path ({e.strerror or e})") from None
    check_out_dir(p.parent, f"{what} {path}: its directory")
    return p
