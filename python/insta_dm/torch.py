"""torch.autograd.Function wrappers of insta_dm's operations.

Every Function's forward calls the library through the numpy bindings (CPU tensors are viewed, not
copied: ``tensor.detach().numpy()`` in, ``torch.from_numpy`` out) and its backward calls the
library's analytic backward (not torch autograd through a re-implementation). float32 and float64
tensors are supported; ``torch.autograd.gradcheck`` passes in float64 (tests/python).

Use the functional forms, which take the same ``preset=`` / ``options=`` / keyword overrides as the
numpy functions::

    import insta_dm.torch as idt
    warped, valid, z = idt.inverse_warp(img, depth, pose, K)               # paper conventions
    warped, depth, valid, index = idt.forward_warp(img, d, pose, K, preset="reference")
    loss = idt.reconstruction_loss(target, warped, weight, valid)

or the Function classes directly (``InverseWarp.apply(image, depth, pose, K, ref_depth, options)``
with an ``insta_dm.Options``). Gradients flow to every input the library differentiates: images,
depths, poses, sampled maps, weights, height prior; never to K, masks or valid masks (constants).
"""
import torch

from . import _insta_dm as _m

__all__ = [
    "InverseWarp", "ForwardWarp", "InstanceReconstruction", "SSIM", "PhotometricError", "ReconstructionLoss",
    "DepthInconsistency", "GeometricConsistencyLoss", "SmoothnessLoss", "TranslationPriorLoss", "HeightLoss",
    "inverse_warp", "forward_warp", "instance_reconstruction", "ssim", "photometric_error", "reconstruction_loss",
    "depth_inconsistency", "geometric_consistency_loss", "smoothness_loss", "translation_prior_loss",
    "height_loss", "resolve_options",
]


def _np(t):
    """A zero-copy numpy view of a CPU tensor (any strides), or None."""
    if t is None:
        return None
    if not isinstance(t, torch.Tensor):
        return t
    if t.device.type != "cpu":
        raise ValueError(f"insta_dm.torch: tensors must be on the CPU, got one on {t.device}")
    return t.detach().numpy()


def _t(a):
    return None if a is None else torch.from_numpy(a)


def _scalar(value, like):
    return torch.tensor(value, dtype=like.dtype)


def resolve_options(preset="paper", options=None, **overrides):
    """An insta_dm.Options from a preset name (or an Options) and keyword overrides."""
    if options is None:
        return _m.Options(preset, **overrides)
    if not isinstance(options, _m.Options):
        raise TypeError("options must be an insta_dm.Options or None")
    return options.replace(**overrides) if overrides else options


# ---------------------------------------------------------------------------------------------
# Geometry


class InverseWarp(torch.autograd.Function):
    """(image, depth, pose, K, ref_depth or None, options) -> (warped, valid, computed_depth
    [, sampled_ref]); eq. 2. valid has no gradient."""

    @staticmethod
    def forward(ctx, image, depth, pose, K, ref_depth, options):
        ctx.set_materialize_grads(False)
        out = _m.inverse_warp(_np(image), _np(depth), _np(pose), _np(K), _np(ref_depth), options=options)
        ctx.save_for_backward(image, depth, pose, K, ref_depth)
        ctx.options = options
        out = tuple(_t(a) for a in out)
        ctx.mark_non_differentiable(out[1])
        return out

    @staticmethod
    def backward(ctx, g_warped, g_valid, g_depth, g_ref=None):
        image, depth, pose, K, ref_depth = ctx.saved_tensors
        need = ctx.needs_input_grad
        if not any(need):
            return (None,) * 6
        gi, gd, gp, gr = _m.inverse_warp_backward(
            _np(image), _np(depth), _np(pose), _np(K), grad_warped=_np(g_warped), grad_computed_depth=_np(g_depth),
            ref_depth=_np(ref_depth), grad_sampled_ref=_np(g_ref), needs_image=need[0], needs_depth=need[1],
            needs_pose=need[2], needs_ref_depth=ref_depth is not None and need[4], options=ctx.options)
        return _t(gi), _t(gd), _t(gp), None, _t(gr), None


class ForwardWarp(torch.autograd.Function):
    """(image, depth, pose, K, masks or None, options) -> (warped, depth, valid, source_index
    [, masks]); eq. 3-6 with the winners of the z-buffer held fixed in the backward. valid,
    source_index and masks have no gradient; Options.detach_forward_warp (the reference) gives none
    to depth and pose."""

    @staticmethod
    def forward(ctx, image, depth, pose, K, masks, options):
        ctx.set_materialize_grads(False)
        out = _m.forward_warp(_np(image), _np(depth), _np(pose), _np(K), masks=_np(masks), options=options)
        out = tuple(_t(a) for a in out)
        ctx.save_for_backward(image, depth, pose, K, out[1], out[3])
        ctx.options = options
        ctx.mark_non_differentiable(*out[2:])
        return out

    @staticmethod
    def backward(ctx, g_warped, g_depth, g_valid, g_index, g_masks=None):
        image, depth, pose, K, splat_depth, source_index = ctx.saved_tensors
        need = ctx.needs_input_grad
        if not any(need[:3]):
            return (None,) * 6
        gi, gd, gp = _m.forward_warp_backward(
            _np(image), _np(depth), _np(pose), _np(K), _np(splat_depth), _np(source_index),
            grad_warped=_np(g_warped), grad_depth=_np(g_depth), needs_image=need[0], needs_depth=need[1],
            needs_pose=need[2], options=ctx.options)
        return _t(gi), _t(gd), _t(gp), None, None, None


class InstanceReconstruction(torch.autograd.Function):
    """(source_image, source_depth, target_depth, background, ego_pose, warped_image, warped_depth,
    warped_masks, object_pose, K, options) -> (reconstruction, valid_mask, inconsistency, weight,
    propagated_masks); eq. 12-20. valid_mask and propagated_masks (rounded) have no gradient, nor
    do background, warped_masks and K."""

    @staticmethod
    def forward(ctx, source_image, source_depth, target_depth, background, ego_pose, warped_image, warped_depth,
                warped_masks, object_pose, K, options):
        ctx.set_materialize_grads(False)
        inputs = (source_image, source_depth, target_depth, background, ego_pose, warped_image, warped_depth,
                  warped_masks, object_pose, K)
        out = _m.instance_reconstruction(*(_np(t) for t in inputs), options=options)
        out = tuple(_t(a) for a in out)
        ctx.save_for_backward(*inputs)
        ctx.options = options
        ctx.mark_non_differentiable(out[1], out[4])
        return out

    @staticmethod
    def backward(ctx, g_rec, g_valid, g_incons, g_weight, g_masks):
        inputs = ctx.saved_tensors
        need = ctx.needs_input_grad
        if not any(need):
            return (None,) * 11
        g = _m.instance_reconstruction_backward(
            *(_np(t) for t in inputs), grad_reconstruction=_np(g_rec), grad_inconsistency=_np(g_incons),
            grad_weight=_np(g_weight), needs_source_image=need[0], needs_source_depth=need[1],
            needs_target_depth=need[2], needs_ego_pose=need[4], needs_warped_image=need[5],
            needs_warped_depth=need[6], needs_object_pose=need[8], options=ctx.options)
        g_si, g_sd, g_td, g_ep, g_wi, g_wd, g_op = (_t(a) for a in g)
        return g_si, g_sd, g_td, None, g_ep, g_wi, g_wd, None, g_op, None, None


# ---------------------------------------------------------------------------------------------
# SSIM and losses


class SSIM(torch.autograd.Function):
    """(x, y, c1, c2) -> SSIM map (B, C, H, W)."""

    @staticmethod
    def forward(ctx, x, y, c1, c2):
        ctx.save_for_backward(x, y)
        ctx.constants = (c1, c2)
        return _t(_m.ssim(_np(x), _np(y), c1=c1, c2=c2))

    @staticmethod
    def backward(ctx, g):
        x, y = ctx.saved_tensors
        c1, c2 = ctx.constants
        need = ctx.needs_input_grad
        gx, gy = _m.ssim_backward(_np(x), _np(y), _np(g), needs_x=need[0], needs_y=need[1], c1=c1, c2=c2)
        return _t(gx), _t(gy), None, None


class PhotometricError(torch.autograd.Function):
    """(target, synthesized, options) -> per-pixel photometric error (B, 1, H, W), eq. 21."""

    @staticmethod
    def forward(ctx, target, synthesized, options):
        ctx.save_for_backward(target, synthesized)
        ctx.options = options
        return _t(_m.photometric_error(_np(target), _np(synthesized), options=options))

    @staticmethod
    def backward(ctx, g):
        target, synthesized = ctx.saved_tensors
        need = ctx.needs_input_grad
        gt, gs = _m.photometric_error_backward(_np(target), _np(synthesized), _np(g), needs_target=need[0],
                                               needs_synthesized=need[1], options=ctx.options)
        return _t(gt), _t(gs), None


class ReconstructionLoss(torch.autograd.Function):
    """(target, synthesized, weight, valid, options) -> L_r (a 0-d tensor), eq. 21."""

    @staticmethod
    def forward(ctx, target, synthesized, weight, valid, options):
        ctx.save_for_backward(target, synthesized, weight, valid)
        ctx.options = options
        return _scalar(_m.reconstruction_loss(_np(target), _np(synthesized), _np(weight), _np(valid),
                                              options=options), target)

    @staticmethod
    def backward(ctx, g):
        target, synthesized, weight, valid = ctx.saved_tensors
        need = ctx.needs_input_grad
        gt, gs, gw = _m.reconstruction_loss_backward(
            _np(target), _np(synthesized), _np(weight), _np(valid), float(g), needs_target=need[0],
            needs_synthesized=need[1], needs_weight=need[2], options=ctx.options)
        return _t(gt), _t(gs), _t(gw), None, None


class DepthInconsistency(torch.autograd.Function):
    """(depth_a, depth_b, mask or None) -> D^diff (B, 1, H, W), eq. 17-18."""

    @staticmethod
    def forward(ctx, depth_a, depth_b, mask):
        ctx.save_for_backward(depth_a, depth_b, mask)
        return _t(_m.depth_inconsistency(_np(depth_a), _np(depth_b), _np(mask)))

    @staticmethod
    def backward(ctx, g):
        a, b, mask = ctx.saved_tensors
        need = ctx.needs_input_grad
        ga, gb = _m.depth_inconsistency_backward(_np(a), _np(b), _np(g), _np(mask), needs_a=need[0],
                                                 needs_b=need[1])
        return _t(ga), _t(gb), None


class GeometricConsistencyLoss(torch.autograd.Function):
    """(ddiff, mask) -> L_g, eq. 22."""

    @staticmethod
    def forward(ctx, ddiff, mask):
        ctx.save_for_backward(ddiff, mask)
        return _scalar(_m.geometric_consistency_loss(_np(ddiff), _np(mask)), ddiff)

    @staticmethod
    def backward(ctx, g):
        ddiff, mask = ctx.saved_tensors
        if not ctx.needs_input_grad[0]:
            return None, None
        return _t(_m.geometric_consistency_loss_backward(_np(ddiff), _np(mask), float(g))), None


class SmoothnessLoss(torch.autograd.Function):
    """(depth, image, options) -> L_s, eq. 23 (the image is data)."""

    @staticmethod
    def forward(ctx, depth, image, options):
        ctx.save_for_backward(depth, image)
        ctx.options = options
        return _scalar(_m.smoothness_loss(_np(depth), _np(image), options=options), depth)

    @staticmethod
    def backward(ctx, g):
        depth, image = ctx.saved_tensors
        if not ctx.needs_input_grad[0]:
            return None, None, None
        return _t(_m.smoothness_loss_backward(_np(depth), _np(image), float(g), options=ctx.options)), None, None


class TranslationPriorLoss(torch.autograd.Function):
    """(translation, target_depth, target_masks, warped_depth, warped_masks, K, options) -> L_t,
    eq. 24 (depth gradients only with translation_prior_constant=False)."""

    @staticmethod
    def forward(ctx, translation, target_depth, target_masks, warped_depth, warped_masks, K, options):
        inputs = (translation, target_depth, target_masks, warped_depth, warped_masks, K)
        ctx.save_for_backward(*inputs)
        ctx.options = options
        return _scalar(_m.translation_prior_loss(*(_np(t) for t in inputs), options=options), translation)

    @staticmethod
    def backward(ctx, g):
        inputs = ctx.saved_tensors
        need = ctx.needs_input_grad
        gt, gtd, gwd = _m.translation_prior_loss_backward(
            *(_np(t) for t in inputs), float(g), needs_translation=need[0], needs_target_depth=need[1],
            needs_warped_depth=need[3], options=ctx.options)
        return _t(gt), _t(gtd), None, _t(gwd), None, None, None


class HeightLoss(torch.autograd.Function):
    """(depth, masks, K, height_prior (0-d tensor), options) -> L_h, eq. 25."""

    @staticmethod
    def forward(ctx, depth, masks, K, height_prior, options):
        ctx.save_for_backward(depth, masks, K, height_prior)
        ctx.options = options
        return _scalar(_m.height_loss(_np(depth), _np(masks), _np(K), float(height_prior), options=options), depth)

    @staticmethod
    def backward(ctx, g):
        depth, masks, K, height_prior = ctx.saved_tensors
        need = ctx.needs_input_grad
        gd, gp = _m.height_loss_backward(_np(depth), _np(masks), _np(K), float(height_prior), float(g),
                                         needs_depth=need[0], options=ctx.options)
        gp = torch.tensor(gp, dtype=height_prior.dtype).reshape(height_prior.shape) if need[3] else None
        return _t(gd), None, None, gp, None


# ---------------------------------------------------------------------------------------------
# Functional forms: same arguments as the numpy functions.


def inverse_warp(image, depth, pose, K, ref_depth=None, *, preset="paper", options=None, **overrides):
    """Differentiable insta_dm.inverse_warp -> (warped, valid, computed_depth[, sampled_ref])."""
    return InverseWarp.apply(image, depth, pose, K, ref_depth, resolve_options(preset, options, **overrides))


def forward_warp(image, depth, pose, K, alpha=None, masks=None, *, preset="paper", options=None, **overrides):
    """Differentiable insta_dm.forward_warp -> (warped, depth, valid, source_index[, masks])."""
    return ForwardWarp.apply(image, depth, pose, K, masks,
                             resolve_options(preset, options, upsample=alpha, **overrides))


def instance_reconstruction(source_image, source_depth, target_depth, background, ego_pose, warped_image,
                            warped_depth, warped_masks, object_pose, K, *, preset="paper", options=None,
                            **overrides):
    """Differentiable insta_dm.instance_reconstruction -> (reconstruction, valid_mask, inconsistency,
    weight, propagated_masks)."""
    return InstanceReconstruction.apply(source_image, source_depth, target_depth, background, ego_pose,
                                        warped_image, warped_depth, warped_masks, object_pose, K,
                                        resolve_options(preset, options, **overrides))


def ssim(x, y, *, c1=0.01 ** 2, c2=0.03 ** 2):
    """Differentiable SSIM map (3x3 box filter, reflection padding)."""
    return SSIM.apply(x, y, c1, c2)


def photometric_error(target, synthesized, *, preset="paper", options=None, **overrides):
    return PhotometricError.apply(target, synthesized, resolve_options(preset, options, **overrides))


def reconstruction_loss(target, synthesized, weight, valid, *, preset="paper", options=None, **overrides):
    return ReconstructionLoss.apply(target, synthesized, weight, valid, resolve_options(preset, options, **overrides))


def depth_inconsistency(depth_a, depth_b, mask=None):
    return DepthInconsistency.apply(depth_a, depth_b, mask)


def geometric_consistency_loss(ddiff, mask):
    return GeometricConsistencyLoss.apply(ddiff, mask)


def smoothness_loss(depth, image, *, preset="paper", options=None, **overrides):
    return SmoothnessLoss.apply(depth, image, resolve_options(preset, options, **overrides))


def translation_prior_loss(translation, target_depth, target_masks, warped_depth, warped_masks, K, *,
                           preset="paper", options=None, **overrides):
    return TranslationPriorLoss.apply(translation, target_depth, target_masks, warped_depth, warped_masks, K,
                                      resolve_options(preset, options, **overrides))


def height_loss(depth, masks, K, height_prior, *, preset="paper", options=None, **overrides):
    if not isinstance(height_prior, torch.Tensor):
        height_prior = torch.tensor(float(height_prior), dtype=depth.dtype)
    return HeightLoss.apply(depth, masks, K, height_prior, resolve_options(preset, options, **overrides))
