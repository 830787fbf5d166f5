"""A run directory's open files, closed together: the base of the run recorders."""

from __future__ import annotations

import csv
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Self


class RunFolder:
    """Creates ``out_dir`` and closes every file opened in it; use as a context manager."""

    def __init__(self, out_dir: str | Path) -> None:
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self._files: list[IO[Any]] = []

    def _open(self, name: str, mode: str = "w", **kwargs: Any) -> IO[Any]:
        f = (self.out_dir / name).open(mode, **kwargs)
        self._files.append(f)
        return f

    def _csv(self, name: str, columns: tuple[str, ...] = ()) -> Any:
        """A csv writer on a new file, with the header row if given (its type is private to csv)."""
        writer = csv.writer(self._open(name, newline=""), lineterminator="\n")
        if columns:
            writer.writerow(columns)
        return writer

    def close(self) -> None:
        for f in self._files:
            f.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
