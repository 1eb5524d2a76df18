"""Helpers shared by several test files (imported as ``helpers``: pytest puts ``tests/`` on ``sys.path``)."""
from __future__ import annotations

import torch

from cimodel import cli


def stream(n: int = 4, T: int = 24, seed: int = 0) -> list[tuple[torch.Tensor, str]]:
    """``n`` noisy demonstrations of each of two 2-D concepts, "up" and "down" (straight strokes)."""
    g = torch.Generator().manual_seed(seed)
    t = torch.linspace(0, 1, T, dtype=torch.float64)[:, None]
    shapes = {"up": torch.tensor([[1.0, 1.0]], dtype=torch.float64),
              "down": torch.tensor([[1.0, -1.0]], dtype=torch.float64)}
    return [(torch.cat([t, t], 1) * shapes[c] * 3 + 0.1 * torch.randn(T, 2, generator=g, dtype=torch.float64), c)
            for _ in range(n) for c in shapes]


def run_cli(argv: list[str]) -> int:
    """``cimodel ARGV``'s exit status."""
    try:
        return cli.main(argv)
    except SystemExit as exc:
        return int(exc.code)


def one_error_line(capsys) -> str:
    """The one ``cimodel: error: ...`` line a refused command printed."""
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("cimodel: error: "), err
    return err[0]
