"""Errors raised for bad input. Each message names the input and what is wrong with it."""


class NgDataError(ValueError):
    """A user-facing error: the CLI prints its message and exits non-zero."""


class UnknownNameError(NgDataError):
    """An object or hand name that is not known; the message lists the valid names."""

    def __init__(self, kind: str, name: str, valid: list[str]):
        self.kind, self.name, self.valid = kind, name, list(dict.fromkeys(valid))  # each name once
        noun, sep, where = kind.partition(" in ")  # "object in /path/store.zarr": "valid objects in ..."
        super().__init__(f"unknown {kind} {name!r}; valid {noun}s{sep}{where}: {', '.join(self.valid)}")


class AssetError(NgDataError):
    """A third-party asset that is neither cached nor obtainable."""
