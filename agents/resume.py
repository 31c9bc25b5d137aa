"""Resume checkpoints of RL runs: SB3's pickles, loaded only when this user's training signed them.

Resuming a run is the one place pickles are loaded (SB3's ``checkpoint.zip`` and DQN's
``replay_buffer.pkl``), and only those this user's own training wrote: :func:`save_checkpoint`
records their SHA-256 in ``checkpoint.json`` under an HMAC-SHA256 keyed with a per-user secret
kept outside the run folder (see :func:`resume_key_path`), and :func:`verify_checkpoint` refuses
anything whose MAC or digests do not verify before a byte of it is unpickled.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import secrets
import stat
from pathlib import Path
from typing import Any

from agents.agent_files import AgentFileError, sha256_file

__all__ = [
    "CHECKPOINT_FILE",
    "CHECKPOINT_RECORD",
    "REPLAY_BUFFER_FILE",
    "resume_key_path",
    "save_checkpoint",
    "trust_checkpoint",
    "verify_checkpoint",
]


RESUME_FORMAT = "scalenet-sim/sb3-resume"
RESUME_FORMAT_VERSION = 1
CHECKPOINT_FILE = "checkpoint.zip"
REPLAY_BUFFER_FILE = "replay_buffer.pkl"
CHECKPOINT_RECORD = "checkpoint.json"
STATE_DIR_ENV = "SCALENET_SIM_STATE_DIR"


def _sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def resume_key_path() -> Path:
    """Where this user's resume key lives: outside every run folder.

    ``$SCALENET_SIM_STATE_DIR/resume.key`` when that variable is set (tests), else
    ``$XDG_STATE_HOME/scalenet-sim/resume.key``, else ``~/.local/state/scalenet-sim/resume.key``.
    """
    override = os.environ.get(STATE_DIR_ENV)
    if override:
        return Path(override) / "resume.key"
    state = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(state) / "scalenet-sim" / "resume.key"


def _resume_key(create: bool) -> bytes:
    """This user's 32-byte secret (created with mode 0600 on first use when ``create``).

    Raises:
        AgentFileError: the key is missing (and not to be created), not a regular file of this
            user's, readable or writable by others, or malformed.
    """
    path = resume_key_path()
    if create and not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        try:
            descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:  # another process made it first: use that one
            pass
        else:
            with os.fdopen(descriptor, "w") as handle:
                handle.write(secrets.token_hex(32) + "\n")
    try:
        info = os.lstat(path)
    except FileNotFoundError:
        raise AgentFileError(
            f"{path}: missing — no checkpoint was ever written by this user here, so no "
            "checkpoint can be trusted (the key is created by the first save_checkpoint)"
        ) from None
    if not stat.S_ISREG(info.st_mode):
        raise AgentFileError(f"{path}: the resume key must be a regular file (not a link)")
    if hasattr(os, "getuid") and (info.st_uid != os.getuid() or info.st_mode & 0o077):
        raise AgentFileError(
            f"{path}: the resume key must be owned by this user and readable by no one else "
            f"(mode 0600); it is mode {stat.S_IMODE(info.st_mode):04o}, uid {info.st_uid}"
        )
    text = path.read_text().strip()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise AgentFileError(f"{path}: not a resume key (expected 64 hexadecimal digits)")
    return key


def _record_mac(key: bytes, files: dict[str, str]) -> str:
    message = json.dumps(
        {"format": RESUME_FORMAT, "format_version": RESUME_FORMAT_VERSION, "files": files},
        sort_keys=True,
        separators=(",", ":"),
    )
    return hmac.new(key, message.encode(), hashlib.sha256).hexdigest()


def _write_record(record: Path, files: dict[str, str]) -> None:
    document = {
        "format": RESUME_FORMAT,
        "format_version": RESUME_FORMAT_VERSION,
        "files": files,
        "mac": _record_mac(_resume_key(create=True), files),
    }
    tmp = record.with_name(record.name + ".tmp")
    tmp.write_text(json.dumps(document, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, record)


def save_checkpoint(model: Any, path: str | os.PathLike) -> None:
    """``checkpoint.zip`` (+ ``replay_buffer.pkl`` for DQN) and the ``checkpoint.json`` vouching.

    SB3 writes the two files with pickle, for its own resume; ``checkpoint.json`` records their
    SHA-256 under an HMAC-SHA256 with this user's resume key (:func:`resume_key_path`), so
    :func:`verify_checkpoint` can tell them from files this user did not write. All three are
    written to temporary names first and then renamed.

    Args:
        model: the SB3 algorithm being trained.
        path: where ``checkpoint.zip`` goes (the record and the buffer go beside it).
    """
    path = Path(path)
    written = {path.name: path.with_name(path.stem + ".tmp.zip")}
    model.save(written[path.name])
    if getattr(model, "replay_buffer", None) is not None:
        written[REPLAY_BUFFER_FILE] = path.with_name("replay_buffer.tmp.pkl")
        model.save_replay_buffer(written[REPLAY_BUFFER_FILE])
    files = {name: sha256_file(tmp) for name, tmp in written.items()}
    record = path.with_name(CHECKPOINT_RECORD)
    tmp_record = record.with_name("checkpoint.tmp.json")
    _write_record(tmp_record, files)
    for name, tmp in written.items():
        os.replace(tmp, path.with_name(name))
    os.replace(tmp_record, record)


def trust_checkpoint(out: str | os.PathLike) -> Path:
    """Vouch for a run folder's ``checkpoint.zip`` (+ ``replay_buffer.pkl``) as this user's own.

    Only for files you know your own training wrote, e.g. a checkpoint saved before checkpoints
    were signed, or one that a crash left out of step with its ``checkpoint.json``: signing is
    what lets ``train_agent(resume=True)`` and :func:`agents.rl.finalize_agent` unpickle them.

    Returns:
        The ``checkpoint.json`` written.
    """
    out = Path(out)
    checkpoint = out / CHECKPOINT_FILE
    if not checkpoint.is_file():
        raise FileNotFoundError(f"{checkpoint} does not exist: nothing to trust")
    files = {CHECKPOINT_FILE: sha256_file(checkpoint)}
    if (out / REPLAY_BUFFER_FILE).is_file():
        files[REPLAY_BUFFER_FILE] = sha256_file(out / REPLAY_BUFFER_FILE)
    _write_record(out / CHECKPOINT_RECORD, files)
    return out / CHECKPOINT_RECORD


def verify_checkpoint(out: str | os.PathLike) -> dict[str, bytes]:
    """The bytes of a run folder's checkpoint pickles, once proven to be this user's own.

    What is trusted, and why: SB3's ``checkpoint.zip`` and ``replay_buffer.pkl`` are pickles, and
    unpickling runs whatever code the file names. They are unpickled only when ``checkpoint.json``
    carries a valid HMAC-SHA256, under this user's secret resume key (:func:`resume_key_path`:
    outside the run folder, mode 0600), of their SHA-256 digests — which only this user's own
    :func:`save_checkpoint` (or an explicit :func:`trust_checkpoint`) produces. A folder copied
    from another user or machine, or a pickle replaced or edited after it was written, is refused.
    The files are read once and the digests checked on those bytes, which are then what is
    unpickled (nothing can swap a file between the check and the load).

    Returns:
        ``{file name: bytes}`` for ``checkpoint.zip`` and, when recorded, ``replay_buffer.pkl``.

    Raises:
        AgentFileError: naming the file and the field that does not verify; nothing is unpickled.
    """
    out = Path(out)
    record = out / CHECKPOINT_RECORD
    if not record.is_file():
        raise AgentFileError(
            f"{record}: missing — {out / CHECKPOINT_FILE} holds pickled Python objects, which are "
            "loaded only when checkpoint.json proves that this user's own training wrote them. If "
            "you did write them (a run from before checkpoints were signed), vouch for them once "
            f"with agents.rl.trust_checkpoint({str(out)!r}); otherwise start a new run"
        )
    try:
        document = json.loads(record.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise AgentFileError(f"{record}: not valid JSON ({error})") from None
    if not isinstance(document, dict) or document.get("format") != RESUME_FORMAT:
        found = document.get("format") if isinstance(document, dict) else type(document).__name__
        raise AgentFileError(f"{record}: field 'format' is {found!r}, expected {RESUME_FORMAT!r}")
    if document.get("format_version") != RESUME_FORMAT_VERSION:
        raise AgentFileError(
            f"{record}: field 'format_version' is {document.get('format_version')!r}, expected "
            f"{RESUME_FORMAT_VERSION}"
        )
    files = document.get("files")
    known = (CHECKPOINT_FILE, REPLAY_BUFFER_FILE)
    if (
        not isinstance(files, dict)
        or CHECKPOINT_FILE not in files
        or any(name not in known or not isinstance(v, str) for name, v in files.items())
    ):
        raise AgentFileError(
            f"{record}: field 'files' must map {CHECKPOINT_FILE!r} (and optionally "
            f"{REPLAY_BUFFER_FILE!r}) to SHA-256 digests; got {files!r}"
        )
    mac = document.get("mac")
    key = _resume_key(create=False)
    if not isinstance(mac, str) or not hmac.compare_digest(mac, _record_mac(key, files)):
        raise AgentFileError(
            f"{record}: field 'mac' does not verify with this user's resume key "
            f"({resume_key_path()}): the checkpoint was written by another user or machine, or "
            "checkpoint.json was edited; its pickles are not loaded"
        )
    if REPLAY_BUFFER_FILE not in files and (out / REPLAY_BUFFER_FILE).exists():
        raise AgentFileError(
            f"{out / REPLAY_BUFFER_FILE}: not recorded in field 'files' of {record}; it was not "
            "written with this checkpoint and is not loaded"
        )
    verified = {}
    for name, digest in files.items():
        path = out / name
        if not path.is_file():
            raise AgentFileError(f"{path}: missing (recorded in field 'files' of {record})")
        data = path.read_bytes()
        if _sha256_bytes(data) != digest:
            raise AgentFileError(
                f"{path}: SHA-256 does not match field 'files.{name}' of {record} — the file "
                "changed after this user's training wrote it; it is not loaded"
            )
        verified[name] = data
    return verified
