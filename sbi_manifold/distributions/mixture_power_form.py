r"""The density of an antipodal power-spherical mixture written in powers, not logarithms.

An antipodal mixture :math:`p(x) = \sum_k w_k \tfrac12 (f_k(x) + f_k(-x))` of power-spherical
components :math:`f_k(x) = C_k (1 + \nu_k^\top x)^{\kappa_k}` is, with
:math:`b^\pm_k = (1 \pm |\nu_k^\top x|) / 2`, a weighted sum of powers
:math:`(b^+_k)^{\kappa_k} + (b^-_k)^{\kappa_k}`. Where every concentration is moderate
(:data:`POWER_FORM_MAX_CONCENTRATION`) the sum neither underflows nor loses precision, and
evaluating it directly takes about half the tensor operations of the log-sum-exp form, which
matters in the MAP's inner loop (:class:`~sbi_manifold.distributions.PowerSphericalMixture`
chooses the form).
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["POWER_FORM_MAX_CONCENTRATION", "antipodal_power_form"]


#: Largest concentration for which :func:`antipodal_power_form` is used, per dtype: the
#: density of every component is at least 2^-kappa times its weight there, far above the
#: smallest normal number, so the sum of powers neither underflows nor loses precision.
POWER_FORM_MAX_CONCENTRATION = {torch.float32: 60.0, torch.float64: 500.0}


def antipodal_power_form(value: Tensor, constants: tuple, need_grad: bool) -> tuple:
    r"""log p and its gradient for an antipodal mixture with concentrations in [1, 60] (float32),
    in powers rather than logarithms (about 18 tensor operations instead of 30).

    With :math:`s_k = |\nu_k^\top x|`, :math:`b^\pm_k = (1 \pm s_k) / 2` and
    :math:`w'_k = \exp(c_k - \max_j c_j)`,

    .. math:: \log p = \max_j c_j + \log \sum_k w'_k \big((b^+_k)^{\kappa_k}
              + (b^-_k)^{\kappa_k}\big), \qquad
              \nabla_x \log p = \frac{\sum_k w'_k \tfrac{\kappa_k}{2}
              \operatorname{sign}(t_k) \big((b^+_k)^{\kappa_k - 1} - (b^-_k)^{\kappa_k - 1}\big)
              \nu_k}{\sum_k w'_k \big((b^+_k)^{\kappa_k} + (b^-_k)^{\kappa_k}\big)}.

    :math:`b^+ \ge 1/2`, so the sum is at least :math:`2^{-\kappa}`; :math:`b^- = 1 - b^+` is
    exact; :math:`\kappa \ge 1` keeps the gradient's powers finite at :math:`b^- = 0`. As in
    the logarithmic form, x enters through :math:`|t_k|` only: :math:`p(x) = p(-x)` bit for
    bit.
    """
    locs_t, kappa, kappa_m1, w, grad_locs, top, half_t, one = constants
    t = value @ locs_t
    s = t.abs().clamp_max_(1.0)
    b_plus = torch.add(half_t, s, alpha=0.5)
    b_minus = one - b_plus
    if not need_grad:
        density = b_plus.pow(kappa).add_(b_minus.pow(kappa)) @ w
        return torch.log(density).add_(top), None
    # b^kappa = b b^(kappa - 1): the powers of the gradient give the density's too.
    q_plus, q_minus = b_plus.pow(kappa_m1), b_minus.pow(kappa_m1)
    density = torch.addcmul(b_plus * q_plus, b_minus, q_minus) @ w
    slope = q_plus.sub_(q_minus).mul_(torch.sign(t))
    return torch.log(density).add_(top), (slope @ grad_locs).div_(density.unsqueeze(-1))
