"""Two-kernel GPR surrogates of cycle time and vibration over ``(v, a, j)`` (docs/method.md §5).

Reference: docs/method.md §5 (the paper's §4.2-4.3, eqs. 20-29): one Gaussian-process regression
per output, inputs and outputs normalised, the two-scale squared-exponential ARD covariance of
:mod:`agent.model.kernels`, hyperparameters by maximising the log marginal likelihood.

This module is the one surrogate of a campaign: every model-based proposal
(:mod:`agent.model.acquisition`), the GA polish, ``status`` and the report use it. Per output
one ``SingleTaskGP`` (:func:`build_gp`) with :class:`~agent.model.kernels.TwoScaleRBFKernel`,
inputs mapped to the unit cube over the search box by a ``Normalize`` input transform and a
``Standardize`` outcome transform; both, with their priors, make one BoTorch ``Model``
(:class:`SurrogateModel`) whose posterior is in raw units, for BoTorch's acquisition
functions and optimisers.

Plain data in and out::

    gp = TwoKernelGPR(bounds={"v": (1000, 3000), "a": (2e4, 8e4), "j": (5e5, 2.5e6)})
    gp.fit(X, Y, Yvar)            # X (n, 3) mm/s, mm/s², mm/s³;  Y, Yvar (n, 2): s, m/s²
    mean, std = gp.predict(Xnew)  # (m, 2) each, raw units
    err = gp.loo_errors()         # (n, 2) y_i − μ_{−i}(x_i), raw units

Column order is :data:`OUTPUTS` = ``("cycle_time", "vibration")`` everywhere; inputs are
:data:`INPUTS` = ``("v", "a", "j")``.

With ``cycle_time_prior`` (a :class:`~agent.model.priors.CycleTimePrior`, ``[campaign]
surrogate = "cycle_time"`` or ``"physics"``) the cycle-time GP is fitted to ``T − T_model(x)``
and every prediction adds ``T_model(x)`` back: the analytic cycle time of docs/method.md §1 is its
prior mean. With ``vibration_prior`` (a :class:`~agent.model.priors.VibrationPrior`,
``surrogate = "physics"``) the vibration GP is fitted to ``z = log A − log φ(x)`` and
predictions are ``A = φ(x)·exp(z)``: log-normal, with mean ``φ·exp(μ + σ²/2)``. Everything
public stays in raw units (s, m/s²).
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager

import numpy as np
import torch
from botorch.acquisition.objective import PosteriorTransform
from botorch.fit import fit_gpytorch_mll
from botorch.models import ModelListGP, SingleTaskGP
from botorch.models.model import Model
from botorch.models.transforms.input import Normalize
from botorch.models.transforms.outcome import Standardize
from botorch.posteriors import Posterior, TransformedPosterior
from gpytorch.mlls import ExactMarginalLogLikelihood
from numpy.typing import ArrayLike, NDArray

from agent.model.kernels import TwoScaleRBFKernel
from agent.model.posterior import IndependentNormalPosterior
from agent.model.priors import CycleTimePrior, VibrationPrior

INPUTS: tuple[str, ...] = ("v", "a", "j")  # mm/s, mm/s², mm/s³
# A GP's raw (unconstrained) hyperparameters by parameter name, each flattened: fit_gp's start.
RawHyperparameters = Mapping[str, Sequence[float]]
OUTPUTS: tuple[str, ...] = ("cycle_time", "vibration")  # s, m/s²
DTYPE = torch.float64  # inputs reach 2.5e6: single precision loses the small length-scales
# Measured by us (2 cores, torch 2.13 CPU, MKL + OpenMP): the GPs and acquisition functions here
# are tiny (n <= a few hundred, d = 3), and with 2 intra-op threads MKL's and OpenMP's worker
# threads contend, making millisecond kernels take 10-400 ms. One thread is 5-20x faster.
TORCH_THREADS = 1
# Ours: an output's physics prior is dropped when the plain GP predicts the trials better:
# when its leave-one-out log predictive density (summed over the trials, nats, in raw units)
# beats the prior's by more than this margin. The margin is the benefit of the doubt the
# prior gets (a Bayes factor of e² ≈ 7): with 3-5 trials one lucky or unlucky point swings
# the sums by a nat or so, and on the cells the prior was built for, it is what makes 4-6
# trials enough.
PRIOR_LPD_MARGIN = 2.0
# Ours: floor of a latent variance in the q = 1 posterior (GP output units², e.g. s² or
# log-ratio²): 1e-18 is σ = 1 ns of cycle time, far below any trial's standard error.
MIN_VARIANCE = 1e-18
# Ours: below this many trials a leave-one-out score says nothing; the prior is kept.
MIN_TRIALS_FOR_CHOICE = 3


@contextmanager
def torch_threads(n: int = TORCH_THREADS) -> Iterator[None]:
    """Run the block with ``n`` torch intra-op threads, restoring the previous count after."""
    previous = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def search_bounds(bounds: Mapping[str, Sequence[float]]) -> NDArray[np.float64]:
    """Search box as a ``(2, 3)`` array ``[[lo_v, lo_a, lo_j], [hi_v, hi_a, hi_j]]``.

    Parameters
    ----------
    bounds : mapping
        ``{"v": (lo, hi), "a": (lo, hi), "j": (lo, hi)}`` in mm/s, mm/s², mm/s³ (the
        ``[search]`` table of the config). Extra keys are an error.

    Returns
    -------
    ndarray of shape (2, 3)
        Lower and upper bounds in :data:`INPUTS` order.
    """
    if set(bounds) != set(INPUTS):
        raise ValueError(f"bounds must have exactly the keys {INPUTS}, got {sorted(bounds)}")
    box = np.empty((2, len(INPUTS)))
    for d, name in enumerate(INPUTS):
        pair = np.asarray(bounds[name], dtype=float)
        if pair.shape != (2,) or not np.all(np.isfinite(pair)) or not pair[0] < pair[1]:
            raise ValueError(f"bounds[{name!r}] must be a finite (lo, hi) with lo < hi, "
                             f"got {bounds[name]!r}")
        box[:, d] = pair
    return box


def build_gp(
    train_X: torch.Tensor,
    train_y: torch.Tensor,
    train_yvar: torch.Tensor | None,
    bounds: torch.Tensor,
) -> SingleTaskGP:
    """The surrogate of one output (docs/method.md §5), unfitted.

    Parameters
    ----------
    train_X : Tensor of shape (n, d)
        Raw inputs (mm/s, mm/s², mm/s³); mapped to the unit cube by a ``Normalize``
        transform with the fixed search box ``bounds``.
    train_y : Tensor of shape (n, 1)
        Raw output (s or m/s²); z-scored by a ``Standardize`` transform.
    train_yvar : Tensor of shape (n, 1) or None
        Observation-noise variances (SEM² of the repeats) in raw units², or ``None`` to
        learn a homoscedastic noise (BoTorch's default LogNormal noise prior).
    bounds : Tensor of shape (2, d)
        Search box, raw units.

    Returns
    -------
    SingleTaskGP
        Kernel :class:`~agent.model.kernels.TwoScaleRBFKernel` with ``ard_num_dims = d``.
    """
    return SingleTaskGP(
        train_X,
        train_y,
        train_yvar,
        covar_module=TwoScaleRBFKernel(ard_num_dims=train_X.shape[-1]),
        input_transform=Normalize(d=train_X.shape[-1], bounds=bounds),
        outcome_transform=Standardize(m=1),
    )


def fit_gp(model: SingleTaskGP, seed: int = 0, start: RawHyperparameters | None = None) -> SingleTaskGP:
    """Maximise the log marginal likelihood (L-BFGS-B, BoTorch ``fit_gpytorch_mll``).

    From ``start`` (:func:`raw_hyperparameters` of an earlier fit of the same GP, e.g. to one trial
    fewer) where its names and sizes are this model's, else from the model's initial values.
    The restarts ``fit_gpytorch_mll`` draws from the priors after a failed attempt are seeded
    by ``seed``; a fit that converges at once is deterministic anyway. Returns ``model`` in
    eval mode.
    """
    if start is not None:
        _load_hyperparameters(model, start)
    with torch_threads(), torch.random.fork_rng():
        torch.manual_seed(seed)
        fit_gpytorch_mll(ExactMarginalLogLikelihood(model.likelihood, model))
    return model.eval()


def gp_role(output: str, with_prior: bool) -> str:
    """The name of one of a surrogate's GPs: its output (:data:`OUTPUTS`) and whether it models
    the residual of that output's prior (``"vibration/prior"``) or the output itself
    (``"vibration/plain"``)."""
    return f"{output}/{'prior' if with_prior else 'plain'}"


def raw_hyperparameters(model: SingleTaskGP) -> RawHyperparameters:
    """The raw (unconstrained) hyperparameters of ``model``, by parameter name, each flattened."""
    return {name: [float(x) for x in p.detach().reshape(-1)] for name, p in model.named_parameters()}


def _load_hyperparameters(model: SingleTaskGP, start: RawHyperparameters) -> None:
    """Set ``model``'s raw hyperparameters to ``start`` if it names exactly them, with their sizes."""
    params = dict(model.named_parameters())
    if set(start) != set(params) or any(len(start[name]) != p.numel() for name, p in params.items()):
        return
    with torch.no_grad():
        for name, p in params.items():
            p.copy_(torch.as_tensor(start[name], dtype=p.dtype).reshape(p.shape))


def _as_inputs(X: ArrayLike) -> NDArray[np.float64]:
    array = np.asarray(X, dtype=float)
    if array.ndim != 2 or array.shape[1] != len(INPUTS) or not np.all(np.isfinite(array)):
        raise ValueError(f"X must be a finite (n, {len(INPUTS)}) array, got shape {array.shape}")
    return array


def _loo_log_density(gp: SingleTaskGP, log_jacobian: NDArray[np.float64] | float = 0.0) -> float:
    """Leave-one-out log predictive density of a fitted GP's training targets, summed, nats.

    ``log_jacobian`` (per trial) converts it to the raw output's density: ``−log A_i`` for a
    GP of ``log A − log φ``, 0 for a GP of the output or of a shifted output.
    """
    errors, std = _loo_one(gp)
    log_density = -0.5 * np.log(2.0 * np.pi * std**2) - 0.5 * (errors / std) ** 2 + log_jacobian
    return float(np.sum(log_density))


def _loo_one(gp: SingleTaskGP) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """LOO residuals and predictive std of one fitted single-output GP, raw units, (n,) each."""
    with torch.no_grad():
        gp.train()  # training mode: inputs are transformed and the noise is the data's
        try:
            train_x = gp.train_inputs[0]
            prior = gp.likelihood(gp(train_x), train_x)
        finally:
            gp.eval()
        K = prior.covariance_matrix  # (n, n), z-scored units²
        resid = (gp.train_targets - prior.mean).unsqueeze(-1)  # (n, 1)
        K_inv = torch.cholesky_inverse(torch.linalg.cholesky(K))
        K_inv_diag = K_inv.diagonal()
        errors = (K_inv @ resid).squeeze(-1) / K_inv_diag
        scale = gp.outcome_transform.stdvs.squeeze()
        return (errors * scale).numpy(), (K_inv_diag.rsqrt() * scale).numpy()


class LatentPredictor:
    """Latent posterior mean and variance of one fitted output GP at new inputs, raw units.

    Rasmussen & Williams (2006), Algorithm 2.1, with the factors of the training data computed
    once: ``LLᵀ = K + Σ``, ``α = (K + Σ)⁻¹ (y − m(X))``; then ``μ(x) = m(x) + k(x, X) α`` and
    ``σ²(x) = k(x, x) − |L⁻¹ k(X, x)|²`` in z-scored units, un-standardised by the GP's outcome
    transform. The model's own kernel (:meth:`~agent.model.kernels.TwoScaleRBFKernel.frozen`
    at the fitted hyperparameters), mean, noise and transforms are used, so the numbers are
    BoTorch's posterior's to rounding (tests/agent/model/test_surrogate.py); what is left out
    is its per-call machinery (≈ 5 ms against ≈ 0.3 ms a call here), which the GA polish,
    asking for one point at a time hundreds of times, paid on every call.

    Parameters
    ----------
    gp : SingleTaskGP
        Fitted, in eval mode (its ``train_inputs`` are then on the unit cube).
    """

    def __init__(self, gp: SingleTaskGP) -> None:
        with torch.no_grad():
            train_x = gp.train_inputs[0]  # (n, d), unit cube
            noise = gp.likelihood.noise.reshape(-1).expand(train_x.shape[0])  # (n,), z-scored units²
            K = gp.covar_module.forward(train_x, train_x).to_dense() + torch.diag(noise)
            self.gp, self.train_x = gp, train_x
            # The box's Normalize (fit_gp's), applied as its transform computes it: without the
            # module call, the eval-mode checks and the shape check around it, the same numbers.
            assert isinstance(gp.input_transform, Normalize) and not hasattr(gp.input_transform, "indices")
            self.offset, self.coefficient = gp.input_transform.offset, gp.input_transform.coefficient
            self.covariance = gp.covar_module.frozen()
            self.prior_variance = self.covariance(train_x[:1], train_x[:1]).reshape(())  # k(x, x), any x
            self.chol = torch.linalg.cholesky(K)
            residual = (gp.train_targets - gp.mean_module(train_x)).unsqueeze(-1)  # (n, 1)
            self.alpha = torch.cholesky_solve(residual, self.chol)  # (n, 1)

    def __call__(self, X: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``X`` (m, d) raw inputs -> mean and variance, each (m, 1), the GP's output units."""
        x = (X - self.offset) / self.coefficient
        cross = self.covariance(x, self.train_x)  # (m, n)
        mean = self.gp.mean_module(x) + (cross @ self.alpha).squeeze(-1)
        v = torch.linalg.solve_triangular(self.chol, cross.T, upper=False)  # (n, m)
        var = self.prior_variance - (v * v).sum(0)
        raw_mean, raw_var = self.gp.outcome_transform.untransform(mean.unsqueeze(-1), var.unsqueeze(-1))
        return raw_mean, raw_var


class SurrogateModel(Model):
    """Both outputs' GPs with their priors as one BoTorch ``Model`` on the unit cube over the box.

    Inputs ``U`` in ``[0, 1]^3`` are the search box's unit cube (``x = lo + U·(hi − lo)``), so
    a gradient optimiser sees inputs of one scale (in raw units, 1e3..2.5e6, L-BFGS-B crawls);
    outputs are raw units (s, m/s²), priors included (:meth:`posterior`). A one-point
    posterior (``q = 1``, what the searches ask for) comes from each GP's
    :class:`LatentPredictor`; a joint one from the GPs. Built by :meth:`TwoKernelGPR.fit`.

    Parameters
    ----------
    gps : ModelListGP
        The fitted cycle-time and vibration GPs, raw inputs (their ``Normalize`` maps the box).
    bounds : Tensor of shape (2, 3)
        The search box, raw units.
    cycle_time_prior : CycleTimePrior, optional
        The cycle-time GP models ``T − T_model(x)``; torch operators only, so differentiable.
    vibration_prior : VibrationPrior, optional
        The vibration GP models ``log(A/φ(x))``; ``φ`` is numpy code (no gradient in ``x``).
    """

    def __init__(
        self,
        gps: ModelListGP,
        bounds: torch.Tensor,
        cycle_time_prior: CycleTimePrior | None = None,
        vibration_prior: VibrationPrior | None = None,
    ) -> None:
        super().__init__()
        self.gps = gps
        self.register_buffer("lo", bounds[0].clone())
        self.register_buffer("span", (bounds[1] - bounds[0]).clone())
        self.cycle_time_prior = cycle_time_prior
        self.vibration_prior = vibration_prior
        self.latent = [LatentPredictor(gp) for gp in gps.models]

    @property
    def num_outputs(self) -> int:
        return len(OUTPUTS)

    @property
    def batch_shape(self) -> torch.Size:
        return torch.Size([])

    @property
    def differentiable(self) -> bool:
        """Whether the posterior has gradients in ``U`` (no numpy vibration prior in it)."""
        return self.vibration_prior is None

    def posterior(
        self,
        X: torch.Tensor,
        output_indices: list[int] | None = None,
        observation_noise: bool | torch.Tensor = False,
        posterior_transform: PosteriorTransform | None = None,
    ) -> Posterior:
        """Joint posterior of both outputs at unit-cube points, raw units.

        Parameters
        ----------
        X : Tensor of shape (batch..., q, 3)
            Points in the box's unit cube, float64.
        output_indices, observation_noise, posterior_transform
            BoTorch's; only the defaults (both outputs, latent function) are supported, and
            a ``posterior_transform`` is applied to the result.

        Returns
        -------
        Posterior
            An :class:`~agent.model.posterior.IndependentNormalPosterior` for ``q = 1``, else the
            GPs' joint ``GPyTorchPosterior``; wrapped in a ``TransformedPosterior`` with a prior.
            ``mean`` of shape ``batch... x q x 2`` (s, m/s²), latent function (no noise);
            with a cycle-time prior, the GP's posterior shifted by ``T_model(x)`` in column 0
            (a deterministic shift: variances and sample spreads are unchanged); with a
            vibration prior, column 1 is ``φ(x)·exp(z)`` of the log-ratio GP ``z``
            (log-normal moments).
        """
        if output_indices not in (None, list(range(len(OUTPUTS)))) or observation_noise is not False:
            raise NotImplementedError("SurrogateModel gives the latent posterior of both outputs only")
        raw = self.lo.to(X) + X * self.span.to(X)  # unit cube -> mm/s, mm/s², mm/s³
        post = self._latent_posterior(raw)
        if self.cycle_time_prior is not None or self.vibration_prior is not None:
            sample, mean, variance = self.raw_maps(raw)
            post = TransformedPosterior(post, sample_transform=sample, mean_transform=mean,
                                        variance_transform=variance)
        return post if posterior_transform is None else posterior_transform(post)

    def _latent_posterior(self, raw: torch.Tensor) -> Posterior:
        """The GPs' latent posterior at raw ``batch... x q x 3``; for ``q = 1`` (rows
        independent, covariance diagonal) an :class:`~agent.model.posterior.
        IndependentNormalPosterior` of :meth:`latent_moments`: the draws of
        ``ModelListGP.posterior`` bit for bit, without its per-call machinery, and with
        autograd's gradient of ``μ + σ·ε`` for the gradient search (gpytorch's distribution
        reached the same draws through a Cholesky root, whose gradient rounds differently and
        cost ≈ 40 % of each evaluation); joint (``q > 1``) from the GPs."""
        if raw.shape[-2] != 1:
            return self.gps.posterior(raw)
        mean, var = self.latent_moments(raw.reshape(-1, len(INPUTS)))  # (m, 2) each
        # Rounding leaves a variance a hair below 0 at a training point of a near-noiseless GP;
        # the floor keeps the draws' σ = √var (and its gradient) finite.
        var = var.clamp_min(MIN_VARIANCE)
        shape = (*raw.shape[:-1], len(OUTPUTS))  # batch... x 1 x 2
        return IndependentNormalPosterior(mean.reshape(shape), var.reshape(shape))

    def latent_moments(self, raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Both GPs' latent mean and variance at raw points ``raw`` (m, 3): (m, 2) each, the
        GPs' units (before the priors)."""
        mean, var = zip(*(latent(raw) for latent in self.latent), strict=True)
        return torch.cat(mean, -1), torch.cat(var, -1)

    def raw_maps(self, raw: torch.Tensor) -> tuple[Callable, Callable, Callable]:
        """The maps from the GPs' latent samples / (mean, variance) at raw points ``raw`` to raw
        units: the cycle-time prior added to column 0, column 1 ``φ(x)·exp(z)`` of the log-ratio
        GP ``z`` (log-normal moments), each identity without its prior (see :meth:`posterior`)."""
        shift = torch.zeros(raw.shape[:-1], dtype=raw.dtype)
        if self.cycle_time_prior is not None:
            shift = self.cycle_time_prior(raw)
        if self.vibration_prior is None:
            def raw_vibration(z: torch.Tensor, var: torch.Tensor | None = None) -> torch.Tensor:
                return z

            def vibration_var(m: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
                return v
        else:
            # φ is numpy code: a constant factor for autograd (no gradient w.r.t. X through it).
            phi = torch.as_tensor(self.vibration_prior(raw.detach().numpy()), dtype=raw.dtype)

            def raw_vibration(z: torch.Tensor, var: torch.Tensor | None = None) -> torch.Tensor:
                return phi * torch.exp(z if var is None else z + var / 2)  # sample / log-normal mean

            def vibration_var(m: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
                return phi**2 * torch.expm1(v) * torch.exp(2 * m + v)

        return (lambda s: torch.stack([s[..., 0] + shift, raw_vibration(s[..., 1])], -1),
                lambda m, v: torch.stack([m[..., 0] + shift, raw_vibration(m[..., 1], v[..., 1])], -1),
                lambda m, v: torch.stack([v[..., 0], vibration_var(m[..., 1], v[..., 1])], -1))


class TwoKernelGPR:
    """One two-kernel GPR per output, fitted by maximum marginal likelihood (docs/method.md §5).

    ``__init__`` only stores; :meth:`fit` computes; fitted state ends in ``_``.

    Parameters
    ----------
    bounds : mapping
        Search box ``{"v": (lo, hi), "a": (lo, hi), "j": (lo, hi)}``, mm/s, mm/s², mm/s³.
        Inputs are normalised to the unit cube over it (points outside are allowed).
    seed : int, default 0
        Seed of the random restarts that ``fit_gpytorch_mll`` draws if a fit fails.
    cycle_time_prior : CycleTimePrior, optional
        Prior mean of the cycle time, s (``agent.model.priors``); ``None``: zero-mean GP on
        the standardised cycle time, as published (docs/method.md §5).
    vibration_prior : VibrationPrior, optional
        Predicted vibration ``φ(x)``, m/s²; the vibration GP then models ``log(A/φ)``.
    keep_priors : mapping, optional
        A choice to apply without comparing, per output name (``"cycle_time"``,
        ``"vibration"``): True the output's prior, False the plain GP (a campaign between two
        full fits reuses the last one's: :func:`agent.model.priors.between_full_fits`). Each
        output with a prior that it does not name is chosen by comparison (below).
    warm_start : mapping, optional
        Raw hyperparameters to start each GP's fit from, by role (:func:`gp_role`:
        ``"cycle_time/prior"``, ``"vibration/plain"``, …): those of a fit to fewer of the same
        trials (:attr:`raw_hyperparameters_`), so the fit converges in fewer steps. Roles it does
        not name, and GPs whose parameters differ from it, start from the initial values.

    Attributes
    ----------
    X_train_ : ndarray of shape (n, 3)
    Y_train_ : ndarray of shape (n, 2)
    Yvar_train_ : ndarray of shape (n, 2) or None
    bounds_ : ndarray of shape (2, 3)
        The search box as ``[[lo_v, lo_a, lo_j], [hi_v, hi_a, hi_j]]``.
    model_ : SurrogateModel
        The fitted BoTorch model (unit-cube inputs; its ``gps`` the two ``SingleTaskGP``), for
        torch code inside ``agent/`` only.
    cycle_time_prior_, vibration_prior_ : prior or None
        The priors the fitted GPs use: the given ones, or ``None`` where the data chose the
        plain GP (see :attr:`prior_choice_`).
    prior_choice_ : dict
        Per output with a prior: ``{"prior": bool, "lpd_prior": nats, "lpd_plain": nats}``,
        the leave-one-out log predictive densities compared (``None`` below
        :data:`MIN_TRIALS_FOR_CHOICE` trials, where the prior is kept); ``{"prior": bool,
        "reused": True}`` where ``keep_priors`` chose.
    raw_hyperparameters_ : dict
        The fitted hyperparameters of every GP this fit fitted, by role (:func:`gp_role`), in
        the form ``warm_start`` takes.

    Each output's prior is kept unless the plain GP's leave-one-out log predictive density of
    the trials beats it by more than :data:`PRIOR_LPD_MARGIN`. A prior that predicts the cell
    worse than no prior is not followed.
    """

    def __init__(
        self,
        bounds: Mapping[str, Sequence[float]],
        seed: int = 0,
        cycle_time_prior: CycleTimePrior | None = None,
        vibration_prior: VibrationPrior | None = None,
        keep_priors: Mapping[str, bool] | None = None,
        warm_start: Mapping[str, RawHyperparameters] | None = None,
    ) -> None:
        self.bounds = bounds
        self.seed = seed
        self.cycle_time_prior = cycle_time_prior
        self.vibration_prior = vibration_prior
        self.keep_priors = keep_priors
        self.warm_start = warm_start

    # ---------------------------------------------------------------- fit
    def fit(self, X: ArrayLike, Y: ArrayLike, Yvar: ArrayLike | None = None) -> TwoKernelGPR:
        """Fit both GPs.

        Parameters
        ----------
        X : array_like of shape (n, 3)
            Trial parameters ``(v, a, j)``, mm/s, mm/s², mm/s³; ``n >= 2``.
        Y : array_like of shape (n, 2)
            Mean cycle time (s) and vibration (m/s²) of each trial.
        Yvar : array_like of shape (n, 2), optional
            Squared standard errors of those means (s², (m/s²)²), used as fixed observation
            noise; ``None`` learns one noise level per output.

        Returns
        -------
        self
        """
        X = _as_inputs(X)
        Y = np.asarray(Y, dtype=float)
        if Y.shape != (X.shape[0], len(OUTPUTS)) or not np.all(np.isfinite(Y)):
            raise ValueError(f"Y must be a finite ({X.shape[0]}, {len(OUTPUTS)}) array, "
                             f"got shape {Y.shape}")
        if X.shape[0] < 2:
            raise ValueError(f"need at least 2 trials to fit, got {X.shape[0]}")
        if Yvar is not None:
            Yvar = np.asarray(Yvar, dtype=float)
            if Yvar.shape != Y.shape or not np.all(np.isfinite(Yvar)) or np.any(Yvar < 0):
                raise ValueError(f"Yvar must be a finite, non-negative {Y.shape} array, "
                                 f"got shape {Yvar.shape}")
        box = search_bounds(self.bounds)
        X_t = torch.as_tensor(X, dtype=DTYPE)
        bounds_t = torch.as_tensor(box, dtype=DTYPE)
        raw_var = [None if Yvar is None else torch.as_tensor(Yvar[:, k : k + 1], dtype=DTYPE)
                   for k in range(len(OUTPUTS))]

        self.raw_hyperparameters_: dict[str, RawHyperparameters] = {}

        def fitted(k: int, target: NDArray, target_var: torch.Tensor | None, prior: bool) -> SingleTaskGP:
            role = gp_role(OUTPUTS[k], prior)
            y = torch.as_tensor(target.reshape(-1, 1), dtype=DTYPE)
            gp = fit_gp(build_gp(X_t, y, target_var, bounds_t), seed=self.seed + k,
                        start=(self.warm_start or {}).get(role))
            self.raw_hyperparameters_[role] = raw_hyperparameters(gp)
            return gp

        # Per output with a prior: (column, prior, target, its variance, log-Jacobian to raw units).
        with_prior = []
        if self.cycle_time_prior is not None:  # the GP learns T − T_model
            with_prior.append((0, self.cycle_time_prior, Y[:, 0] - self.cycle_time_prior(X), raw_var[0], 0.0))
        if self.vibration_prior is not None:  # the GP learns log(A/φ)
            if np.any(Y[:, 1] <= 0):
                raise ValueError("a vibration prior needs positive vibrations (it models log A)")
            var = None if Yvar is None else torch.as_tensor(Yvar[:, 1:2] / Y[:, 1:2] ** 2, dtype=DTYPE)
            with_prior.append((1, self.vibration_prior, np.log(Y[:, 1]) - np.log(self.vibration_prior(X)),
                               var, -np.log(Y[:, 1])))  # delta method: var(log A)
        models: dict[int, SingleTaskGP | None] = dict.fromkeys(range(len(OUTPUTS)))
        used: dict[int, CycleTimePrior | VibrationPrior | None] = {0: None, 1: None}
        self.prior_choice_: dict[str, dict[str, float | bool] | None] = {}
        for k, prior, target, target_var, log_jac in with_prior:
            given = (self.keep_priors or {}).get(OUTPUTS[k])
            if given is not None:  # the plain GP, if chosen, is fitted below
                models[k], used[k] = (fitted(k, target, target_var, True), prior) if given else (None, None)
                self.prior_choice_[OUTPUTS[k]] = {"prior": given, "reused": True}
                continue
            gp = fitted(k, target, target_var, True)
            models[k], used[k] = gp, prior
            if X.shape[0] < MIN_TRIALS_FOR_CHOICE:
                self.prior_choice_[OUTPUTS[k]] = None
                continue
            plain = fitted(k, Y[:, k], raw_var[k], False)
            lpd_prior, lpd_plain = _loo_log_density(gp, log_jac), _loo_log_density(plain)
            keep = not lpd_plain > lpd_prior + PRIOR_LPD_MARGIN
            if not keep:
                models[k], used[k] = plain, None
            self.prior_choice_[OUTPUTS[k]] = {"prior": keep, "lpd_prior": lpd_prior, "lpd_plain": lpd_plain}
        for k, gp in models.items():
            if gp is None:
                models[k] = fitted(k, Y[:, k], raw_var[k], False)
        self.cycle_time_prior_ = used[0]
        self.vibration_prior_ = used[1]
        self.X_train_, self.Y_train_, self.Yvar_train_ = X, Y, Yvar
        self.bounds_ = box
        gps = ModelListGP(*(models[k] for k in range(len(OUTPUTS)))).eval()
        self.model_ = SurrogateModel(gps, bounds_t, used[0], used[1]).eval()  # type: ignore[arg-type]
        self._noise_free: TwoKernelGPR | None = None  # made on first use (noise_free)
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "model_"):
            raise ValueError("TwoKernelGPR is not fitted yet: call fit(X, Y, Yvar) first")

    # ---------------------------------------------------------------- predict
    def posterior(self, X: torch.Tensor) -> Posterior:
        """Joint posterior of both outputs at raw points, raw units (torch, for code inside
        ``agent/``): :meth:`SurrogateModel.posterior` of ``X`` (``batch... x q x 3``, float64,
        mm/s, mm/s², mm/s³) mapped to the unit cube."""
        self._check_fitted()
        lo = torch.as_tensor(self.bounds_[0], dtype=X.dtype)
        span = torch.as_tensor(self.bounds_[1] - self.bounds_[0], dtype=X.dtype)
        return self.model_.posterior((X - lo) / span)

    def noise_free(self) -> TwoKernelGPR:
        """This surrogate predicting the frame's own vibration, where its vibration prior reads
        the sensor's noise into the index (``VibrationPrior.sensor_noise``, docs/method.md §9.9);
        itself otherwise. The same GPs, with the prior's :meth:`~agent.model.priors.
        VibrationPrior.noise_free` in their predictions, and the trials' vibrations (``Y_train_``,
        ``Yvar_train_``) with the noise's bias divided out, ``A · φ_free(x) / φ(x)``: what a
        search or the polish minimises and normalises its fitness with. Made once per fit."""
        self._check_fitted()
        prior = self.vibration_prior_
        if getattr(prior, "sensor_noise", None) is None:
            return self
        if self._noise_free is not None:
            return self._noise_free
        free_prior = prior.noise_free()  # type: ignore[union-attr]
        share = free_prior(self.X_train_) / prior(self.X_train_)  # type: ignore[misc]
        free = copy.copy(self)
        free.vibration_prior_ = free_prior
        free.Y_train_ = self.Y_train_.copy()
        free.Y_train_[:, 1] *= share
        if self.Yvar_train_ is not None:
            free.Yvar_train_ = self.Yvar_train_.copy()
            free.Yvar_train_[:, 1] *= share**2
        bounds = torch.as_tensor(self.bounds_, dtype=DTYPE)
        free.model_ = SurrogateModel(self.model_.gps, bounds, self.cycle_time_prior_, free_prior).eval()
        self._noise_free = free
        return free

    def predict(self, X: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Posterior mean and standard deviation of both outputs, one batched call.

        The moments of :meth:`posterior`, from each GP's closed-form predictive
        (:class:`LatentPredictor`) instead of BoTorch's posterior objects.

        Parameters
        ----------
        X : array_like of shape (m, 3)
            Points ``(v, a, j)``, mm/s, mm/s², mm/s³ (e.g. a whole GA population).

        Returns
        -------
        mean, std : ndarray of shape (m, 2)
            Cycle time (s) and vibration (m/s²); ``std`` is of the latent function (the
            model's uncertainty about the mean response, without observation noise).
        """
        X = _as_inputs(X)
        self._check_fitted()
        with torch.no_grad(), torch_threads():
            X_t = torch.as_tensor(X, dtype=DTYPE)
            latent_mean, latent_var = self.model_.latent_moments(X_t)
            _, to_mean, to_variance = self.model_.raw_maps(X_t)
            mean = to_mean(latent_mean, latent_var).numpy()
            std = to_variance(latent_mean, latent_var).clamp_min(0.0).sqrt().numpy()
        return mean, std

    def sample(self, X: ArrayLike, n_samples: int, seed: int = 0) -> NDArray[np.float64]:
        """Joint posterior samples of both outputs at ``X`` (for fitness under uncertainty).

        Returns
        -------
        ndarray of shape (n_samples, m, 2)
            Cycle time (s) and vibration (m/s²) sample paths.
        """
        X = _as_inputs(X)
        with torch.no_grad(), torch_threads(), torch.random.fork_rng():
            torch.manual_seed(seed)
            post = self.posterior(torch.as_tensor(X, dtype=DTYPE))
            return post.rsample(torch.Size([n_samples])).numpy()

    # ---------------------------------------------------------------- diagnostics
    def loo_errors(
        self, return_std: bool = False
    ) -> NDArray[np.float64] | tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Closed-form leave-one-out errors ``y_i − μ_{−i}(x_i)`` at fixed hyperparameters.

        Rasmussen & Williams (2006), eqs. 5.10-5.12: with ``K`` the training covariance
        including noise, ``α = K⁻¹ (y − m)``, the LOO residual is ``α_i / [K⁻¹]_ii`` and the LOO
        predictive variance ``1 / [K⁻¹]_ii``.

        Parameters
        ----------
        return_std : bool, default False
            Also return the LOO predictive standard deviations (noise included).

        Returns
        -------
        errors : ndarray of shape (n, 2)
            Raw units (s, m/s²); with a vibration prior the vibration column is converted from
            the log-ratio GP's residuals.
        std : ndarray of shape (n, 2), only if ``return_std``
        """
        self._check_fitted()
        errors, std = zip(*(_loo_one(gp) for gp in self.model_.gps.models), strict=True)
        errors, std = np.stack(errors, axis=1), np.stack(std, axis=1)
        if self.vibration_prior_ is not None:  # log(A/φ) residuals e -> A − φ·exp(μ₋ᵢ) = A(1 − e^−e)
            predicted = self.Y_train_[:, 1] * np.exp(-errors[:, 1])
            errors[:, 1] = self.Y_train_[:, 1] - predicted
            std[:, 1] = predicted * std[:, 1]  # delta method
        return (errors, std) if return_std else errors

    def loo_summary(self) -> dict[str, dict[str, float]]:
        """LOO fit quality per output, plain floats (for ``quietframe status``).

        Returns
        -------
        dict
            ``{output: {"rmse": ..., "rmse_over_std": ..., "mean_abs_z": ...}}``: the LOO root
            mean square error (raw units), the same divided by the output's standard deviation
            over the data (≈ 1 means no better than the mean, ≪ 1 good), and the mean |z| of
            the LOO residuals (≈ 0.8 for a calibrated model).
        """
        errors, std = self.loo_errors(return_std=True)
        summary = {}
        for k, name in enumerate(OUTPUTS):
            rmse = float(np.sqrt(np.mean(errors[:, k] ** 2)))
            spread = float(np.std(self.Y_train_[:, k]))
            summary[name] = {
                "rmse": rmse,
                "rmse_over_std": rmse / spread if spread > 0 else float("nan"),
                "mean_abs_z": float(np.mean(np.abs(errors[:, k] / std[:, k]))),
            }
        return summary

    @torch.no_grad()
    def hyperparameters(self) -> dict[str, dict[str, list[float] | float]]:
        """Fitted kernel hyperparameters per output, plain floats (unit-cube / z-scored units).

        Returns
        -------
        dict
            ``{output: {"trend_lengthscale": [ℓ_v, ℓ_a, ℓ_j], "trend_outputscale": σ1²,
            "valley_lengthscale": [...], "valley_outputscale": σ2²}}``.
        """
        self._check_fitted()
        out = {}
        for name, gp in zip(OUTPUTS, self.model_.gps.models, strict=True):
            kernel = gp.covar_module
            out[name] = {
                "trend_lengthscale": kernel.trend.base_kernel.lengthscale[0].tolist(),
                "trend_outputscale": float(kernel.trend.outputscale),
                "valley_lengthscale": kernel.valley.base_kernel.lengthscale[0].tolist(),
                "valley_outputscale": float(kernel.valley.outputscale),
            }
        return out
