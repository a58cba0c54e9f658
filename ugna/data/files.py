"""Reading the files users hand us (or that we wrote and a user may have damaged): JSON
documents and PyTorch files, each failing with one line that names the file and what is wrong.

PyTorch files are read with ``torch.load(weights_only=True)``: tensors and plain data only, no
code runs. A refused file is reported in our words; PyTorch's own text (which advises retrying
with ``weights_only=False``, i.e. running whatever the file holds) never reaches the user.
Does not own: what the documents mean (their readers check their fields).
"""
from __future__ import annotations

import json
import pickle
import re
import warnings
from pathlib import Path
from typing import Any

from ugna.errors import UgnaError


def read_json(path: str | Path, what: str = "JSON file") -> Any:
    """The parsed JSON document at `path`; `UgnaError` naming the file and line if it is not."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise UgnaError(f"{path}: {what} is missing") from None
    except (OSError, UnicodeDecodeError) as e:
        raise UgnaError(f"{path}: {what} is unreadable ({getattr(e, 'strerror', None) or e})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise UgnaError(f"{path}:{e.lineno}: {what} is not valid JSON ({e.msg}, column "
                        f"{e.colno})") from None


def read_json_object(path: str | Path, what: str = "JSON file") -> dict:
    """`read_json` of a document that must be a JSON object."""
    doc = read_json(path, what)
    if not isinstance(doc, dict):
        raise UgnaError(f"{path}: {what} must be a JSON object, got {type(doc).__name__}")
    return doc


def load_torch(path: str | Path, what: str = "PyTorch file") -> Any:
    """``torch.load(path, weights_only=True)`` on the CPU, every failure one `UgnaError` line."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise UgnaError(f"{path}: {what} is missing")
    try:
        with warnings.catch_warnings():  # e.g. its note on a plain pickle's protocol
            warnings.simplefilter("ignore")
            return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch's text is not for our users (see the module docstring)
        found = re.search(r"GLOBAL ([\w.]+)", str(e)) if isinstance(e, pickle.UnpicklingError) else None
        if found:
            raise UgnaError(f"{path}: refused: {what} holds a Python object ({found.group(1)}) "
                            "that is not a tensor or plain data; reading it could run code") from None
        raise UgnaError(f"{path}: {what} is not a readable PyTorch file of tensors and plain "
                        "data (truncated, damaged or another format)") from None


def load_torch_dict(path: str | Path, what: str = "PyTorch file") -> dict:
    """`load_torch` of a file that must hold a dict."""
    obj = load_torch(path, what)
    if not isinstance(obj, dict):
        raise UgnaError(f"{path}: {what} must hold a dict, got {type(obj).__name__}")
    return obj
