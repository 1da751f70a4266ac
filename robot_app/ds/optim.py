"""AdamW on one flat parameter vector: a handful of tensor operations per step.

The parameters of a training phase become views into one contiguous vector, so the moment
updates, the weight decay, the gradient clipping and its finiteness check are each one
operation on one tensor instead of a loop over parameters. It also keeps `torch.optim` out of
the process: constructing its first optimiser imports ``torch._dynamo``, which took ~2 s of
every `learn` (measured with ``python -X importtime``).

The update is torch's AdamW (decoupled weight decay, bias-corrected moments) with
``torch.nn.utils.clip_grad_norm_``'s clipping; `tests/test_optim.py` checks it against both.
"""

import math

import torch

BETAS = (0.9, 0.999)  # moment decay rates (torch.optim.AdamW's defaults)
EPS = 1e-8            # added to the root of the second moment (torch's default)
CLIP_EPS = 1e-6       # clip factor max_norm / (norm + CLIP_EPS), as clip_grad_norm_ computes it


def flat_gradient(params) -> torch.Tensor:
    """The parameters' gradients as one flat vector (zeros where a parameter got none)."""
    return torch.cat([torch.zeros(p.numel(), dtype=p.dtype) if p.grad is None else p.grad.reshape(-1)
                      for p in params])


class FlatAdamW:
    """AdamW over `params`, which become views into one flat vector (their values are kept).

    Parameters
    ----------
    params : iterable of torch.nn.Parameter
        The trained parameters (all of one dtype).
    lr : float
        Learning rate; may be changed between steps.
    weight_decay : float
        Decoupled weight decay per unit learning rate.
    """

    def __init__(self, params, lr: float, weight_decay: float = 0.0):
        self.params = list(params)
        with torch.no_grad():
            self.flat = torch.cat([p.detach().reshape(-1) for p in self.params])
            offset = 0
            for p in self.params:
                p.data = self.flat[offset:offset + p.numel()].view_as(p)
                offset += p.numel()
        self.exp_avg = torch.zeros_like(self.flat)
        self.exp_avg_sq = torch.zeros_like(self.flat)
        self.steps = 0
        self.lr = lr
        self.weight_decay = weight_decay


    @torch.no_grad()
    def step(self, grad: torch.Tensor, max_norm: float) -> bool:
        """Clip the flat gradient to `max_norm` and take one AdamW step.

        Returns False, and changes nothing, if the gradient is not finite.
        """
        norm = float(torch.linalg.vector_norm(grad))
        if not math.isfinite(norm):
            return False
        if norm + CLIP_EPS > max_norm:
            grad = grad * (max_norm / (norm + CLIP_EPS))
        self.steps += 1
        beta1, beta2 = BETAS
        self.exp_avg.lerp_(grad, 1 - beta1)
        self.exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
        self.flat.mul_(1 - self.lr * self.weight_decay)
        denom = (self.exp_avg_sq / (1 - beta2 ** self.steps)).sqrt_().add_(EPS)
        self.flat.addcdiv_(self.exp_avg, denom, value=-self.lr / (1 - beta1 ** self.steps))
        return True
