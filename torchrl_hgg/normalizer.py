"""Running mean/std normalisation of observations and goals (HER-baselines style)."""

from __future__ import annotations

import torch
from torch import nn


class RunningNormalizer(nn.Module):
    """Normalises inputs by running statistics, clipped, as the HER baselines do.

    Keeps the sum, the sum of squares and the count of every vector it has been
    updated with (in float64, so that ``E[x^2] - E[x]^2`` keeps its precision over
    millions of samples) and maps ``x`` to
    ``clip((x - mean) / max(std, eps), -clip, clip)``. All statistics are
    registered buffers, so they are saved in ``state_dict`` / checkpoints and
    follow ``.to(device)``; they are updated in place, so any module holding a
    reference to them (a target network's parameters, for instance) sees the
    new values. Before the first update it is the identity (mean 0, std 1).

    Reference: Andrychowicz et al., "Hindsight Experience Replay", NeurIPS 2017
    (the OpenAI-baselines implementation: eps ``1e-2``, clip range ``5``).

    Why not TorchRL's ``VecNorm`` or ``ObservationNorm``: both are env
    transforms, so the replay buffer would hold observations normalised by the
    statistics of their collection time (``VecNorm``, with decaying moments)
    or by fixed ones (``ObservationNorm``). HER relabels goals with achieved
    goals and recomputes the rewards from them, so goals must stay raw in the
    buffer and be normalised only as network inputs, at training time, with
    the current cumulative statistics; this module does that, shared by actor,
    critic and their targets.

    Args:
        size (int): size of the last dimension of the normalised inputs.

    Keyword Args:
        eps (float, optional): floor of the standard deviation. Defaults to ``1e-2``.
        clip (float, optional): normalised values are clipped to ``[-clip, clip]``.
            Defaults to ``5.0``.
        device (str or torch.device, optional): where the statistics live.
            Defaults to ``"cpu"``.

    Examples:
        >>> import torch
        >>> norm = RunningNormalizer(2)
        >>> norm.update(torch.tensor([[0.0, 1.0], [2.0, 1.0]]))
        >>> norm.mean, norm.std
        (tensor([1., 1.]), tensor([1.0000, 0.0100]))
        >>> norm(torch.tensor([3.0, 1.05]))
        tensor([2.0000, 5.0000])
        >>> norm(torch.tensor([30.0, 1.0]))
        tensor([5., 0.])
    """

    def __init__(
        self,
        size: int,
        *,
        eps: float = 1e-2,
        clip: float = 5.0,
        device: str | torch.device = "cpu",
    ):
        super().__init__()
        if isinstance(size, bool) or not isinstance(size, int) or size < 1:
            raise ValueError(f"size must be a positive integer, got {size!r}.")
        if not eps > 0:
            raise ValueError(f"eps must be > 0, got {eps!r}.")
        if not clip > 0:
            raise ValueError(f"clip must be > 0, got {clip!r}.")
        self.size = size
        self.eps = float(eps)
        self.clip = float(clip)
        self.register_buffer("sum", torch.zeros(size, dtype=torch.float64, device=device))
        self.register_buffer("sumsq", torch.zeros(size, dtype=torch.float64, device=device))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64, device=device))
        self.register_buffer("mean", torch.zeros(size, device=device))
        self.register_buffer("std", torch.ones(size, device=device))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Adds a batch of vectors (any leading shape, last dim ``size``) to the statistics.

        Examples:
            >>> import torch
            >>> norm = RunningNormalizer(3)
            >>> norm.update(torch.ones(4, 5, 3))
            >>> int(norm.count)
            20
        """
        if x.shape[-1] != self.size:
            raise ValueError(
                f"expected inputs with last dimension {self.size}, got shape {tuple(x.shape)}."
            )
        x = x.detach().reshape(-1, self.size).to(self.sum)
        self.sum.add_(x.sum(0))
        self.sumsq.add_(x.square().sum(0))
        self.count.add_(x.shape[0])
        mean = self.sum / self.count
        var = (self.sumsq / self.count - mean.square()).clamp_min(self.eps**2)
        self.mean.copy_(mean)
        self.std.copy_(var.sqrt())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return ((x - self.mean) / self.std).clamp(-self.clip, self.clip)

    def extra_repr(self) -> str:
        return f"size={self.size}, eps={self.eps}, clip={self.clip}"
