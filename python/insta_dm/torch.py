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

The two-stage pair-level engines have torch twins with the numpy classes' methods, whose backward
is the engines' analytic backward (gradients of both depths, both ego-motions, the object motions
and, for the objective, the height prior; the images are data there, as in the library)::

    syn = idt.InstanceWiseSynthesis(preset="paper")            # eq. 5-18, both directions
    warped = syn.warp(img_1, img_2, d_1, d_2, m_1, m_2, p_12, p_21, K)   # stage A: warped[d].warped_image
    rec = syn.reconstruct(obj_pose_0, obj_pose_1)              # stage B: rec[d].reconstruction, ...

    obj = idt.Objective(preset="reference")                    # eq. 1
    warped = obj.warp(img_1, img_2, d_1, d_2, m_1, m_2, p_12, p_21, K)
    terms = obj.evaluate(obj_posenet(warped), ..., height_prior)   # terms.total is differentiable
    terms.total.backward()

The object poses may depend on the stage-A outputs (the Obj-PoseNet input of eq. 9): the gradient
reaching ``warped[d].warped_image`` (or ``.warped_depth``) is carried back through the forward warp.

The training objective of the paper's three-frame cyclic scheme (Fig. 5), with the re-arranged
Obj-PoseNet batch (§3.3), is ``TrainingObjective``::

    obj = idt.TrainingObjective(variant="full", input_mean=0.45, input_std=0.225)
    first, second = obj.warp([i_0, i_1, i_2], [d_0, d_1, d_2], [m_0, m_1, m_2], [p_0, p_1, p_2, p_3], K)
    terms = obj.evaluate(obj_posenet(first, second), height_prior)
    terms.total.backward()
"""
from collections import namedtuple

import torch

from . import _insta_dm as _m

__all__ = [
    "InverseWarp", "ForwardWarp", "InstanceReconstruction", "SSIM", "PhotometricError", "ReconstructionLoss",
    "DepthInconsistency", "GeometricConsistencyLoss", "SmoothnessLoss", "TranslationPriorLoss", "HeightLoss",
    "inverse_warp", "forward_warp", "instance_reconstruction", "ssim", "photometric_error", "reconstruction_loss",
    "depth_inconsistency", "geometric_consistency_loss", "smoothness_loss", "translation_prior_loss",
    "height_loss", "resolve_options",
    "InstanceWiseWarp", "InstanceWiseReconstruct", "ObjectiveEvaluate", "InstanceWiseSynthesis", "Objective",
    "WarpedFrame", "Reconstruction", "ObjectiveTerms", "instance_wise_synthesis", "objective",
    "TrainingObjectInputs", "TrainingEvaluate", "TrainingObjective", "TrainingTerms",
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
    [, masks]); eq. 3-4 with the winners of the z-buffer held fixed in the backward. valid,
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
    propagated_masks); eq. 10-18. valid_mask and propagated_masks (rounded) have no gradient, nor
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
    """(target, synthesized, options) -> per-pixel photometric error (B, 1, H, W), eq. 19."""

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
    """(target, synthesized, weight, valid, options) -> L_r (a 0-d tensor), eq. 19."""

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
    """(depth_a, depth_b, mask or None) -> D^diff (B, 1, H, W), eq. 15-16."""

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
    """(ddiff, mask) -> L_g, eq. 20."""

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
    """(depth, image, options) -> L_s, eq. 21 (the image is data)."""

    @staticmethod
    def forward(ctx, depth, image, options):
        if not ctx.needs_input_grad[0]:
            return _scalar(_m.smoothness_loss(_np(depth), _np(image), options=options), depth)
        # The loss and dL_s/dD (for dL = 1) in one pass; backward scales it by the upstream gradient.
        loss, grad = _m.smoothness_loss_and_backward(_np(depth), _np(image), 1.0, options=options)
        ctx.grad = _t(grad)
        return _scalar(loss, depth)

    @staticmethod
    def backward(ctx, g):
        if not ctx.needs_input_grad[0]:
            return None, None, None
        return (ctx.grad if float(g) == 1.0 else ctx.grad * g), None, None


class TranslationPriorLoss(torch.autograd.Function):
    """(translation, target_depth, target_masks, warped_depth, warped_masks, K, options) -> L_t,
    eq. 22 (depth gradients only with translation_prior_constant=False)."""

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
    """(depth, masks, K, height_prior (0-d tensor), options) -> L_h, eq. 23."""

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


# ---------------------------------------------------------------------------------------------
# The pair-level engines: InstanceWiseSynthesis (eq. 5-18) and Objective (eq. 1), both directions.
#
# Each engine runs in two stages with the Obj-PoseNet in between, so each is two Functions that
# share the engine (a fresh one per warp):
#   InstanceWiseWarp (stage A)   frames -> per direction the forward-warped image, depth, masks, ...
#   InstanceWiseReconstruct / ObjectiveEvaluate (stage B)   object poses -> reconstruction / terms.
# Stage B takes the depths and ego-motions as inputs again, and its backward is the engine's
# backward, which already carries stage B's gradients through the forward warp (stage A) to them.
# Stage A's backward carries only the gradients that reach its own outputs from elsewhere (the
# Obj-PoseNet input of eq. 9, a loss on the warped depth) through the forward warp, with the
# library's forward_warp_backward, as the engine does for them. By linearity the sum is the
# engine's backward with all upstream gradients at once.

WarpedFrame = namedtuple("WarpedFrame", "background warped_image warped_depth warped_valid warped_masks source_index")
WarpedFrame.__doc__ = """Stage A of one direction d (source frame d+1, target frame 2-d): background mask M^0
(eq. 5), forward-warped image I^fw (the Obj-PoseNet input), depth D^fw, valid mask, rounded masks
M^fw and source index (int32). Differentiable: warped_image, warped_depth."""

Reconstruction = namedtuple("Reconstruction", "reconstruction valid_mask inconsistency weight propagated_masks")
Reconstruction.__doc__ = """Stage B of one direction: I^ (eq. 12), M^ (eq. 14), D^diff (eq. 17), V (eq. 18),
the rounded propagated masks (eq. 13). Differentiable: reconstruction, inconsistency, weight."""

ObjectiveTerms = namedtuple("ObjectiveTerms", "reconstruction geometric smoothness translation height total")
ObjectiveTerms.__doc__ = """The unweighted terms of eq. 1 and the weighted total, 0-d tensors. Only `total` is
differentiable (the library's backward is that of the total; for one term alone, set the other
weights to 0 with the `weights` option)."""

_WARP_FIELDS = WarpedFrame._fields
_REC_FIELDS = Reconstruction._fields
_TERM_FIELDS = ObjectiveTerms._fields
_FRAME_NAMES = ("image_1", "image_2", "depth_1", "depth_2", "masks_1", "masks_2", "ego_pose_12", "ego_pose_21", "K")


class _Pair:
    """One warp of a pair: the numpy-level engine (insta_dm.InstanceWiseSynthesis or
    insta_dm.Objective, which keeps views of the frames' memory) and the frame tensors. `stage_b`
    names the stage-B evaluation the engine holds now, so that a backward of an older one (several
    reconstruct/evaluate calls after one warp) first re-runs it."""

    def __init__(self, engine, frames, names=_FRAME_NAMES):
        self.engine = engine
        self.frames = frames
        self.names = names
        self.versions = tuple(f._version for f in frames)
        self.stage_b = None

    def check(self, fn):
        """The engine reads the frames in place: none may have changed since warp()."""
        for name, f, v in zip(self.names, self.frames, self.versions):
            if f._version != v:
                raise RuntimeError(f"insta_dm.torch: {fn}: '{name}' was modified in place since warp()")

    def ensure(self, token, rerun):
        self.check("backward")
        if self.stage_b is not token:
            rerun()
            self.stage_b = token


def _pair_arg(a, b):
    """A (direction 0, direction 1) pair of numpy views for the engines' backward, or None."""
    return None if a is None and b is None else (_np(a), _np(b))


class InstanceWiseWarp(torch.autograd.Function):
    """(pair, image_1, image_2, depth_1, depth_2, masks_1, masks_2, ego_pose_12, ego_pose_21, K) ->
    the 6 fields of WarpedFrame for direction 0, then for direction 1: stage A of the engine
    `pair` (a _Pair, see InstanceWiseSynthesis.warp). Gradients of warped_image and warped_depth go
    through the forward warp (forward_warp_backward) to depth_d and the ego pose of direction d;
    Options.detach_forward_warp (the reference) gives none. Images, masks and K get none."""

    @staticmethod
    def forward(ctx, pair, image_1, image_2, depth_1, depth_2, masks_1, masks_2, ego_pose_12, ego_pose_21, K):
        ctx.set_materialize_grads(False)
        frames = (image_1, image_2, depth_1, depth_2, masks_1, masks_2, ego_pose_12, ego_pose_21, K)
        pair.engine.warp(*(_np(t) for t in frames))
        out = []
        for d in range(2):
            D = pair.engine.direction(d)
            out += [_t(D[k]) for k in _WARP_FIELDS]
        ctx.save_for_backward(image_1, image_2, depth_1, depth_2, ego_pose_12, ego_pose_21, K,
                              out[2], out[5], out[8], out[11])  # splatted depth, source index per direction
        ctx.options = pair.engine.options
        ctx.mark_non_differentiable(*(out[6 * d + i] for d in range(2) for i in (0, 3, 4, 5)))
        return tuple(out)

    @staticmethod
    def backward(ctx, *g):
        image_1, image_2, depth_1, depth_2, ego_12, ego_21, K, splat_0, index_0, splat_1, index_1 = ctx.saved_tensors
        need = ctx.needs_input_grad  # (pair, image_1, image_2, depth_1, depth_2, masks_1, masks_2, ego_12, ego_21, K)
        grads = [None] * 10
        frames = ((image_1, depth_1, ego_12, splat_0, index_0, 3, 7),
                  (image_2, depth_2, ego_21, splat_1, index_1, 4, 8))
        for d, (image, depth, ego, splat, index, i_depth, i_ego) in enumerate(frames):
            g_image, g_depth = g[6 * d + 1], g[6 * d + 2]
            if (g_image is None and g_depth is None) or not (need[i_depth] or need[i_ego]):
                continue
            _, gd, gp = _m.forward_warp_backward(
                _np(image), _np(depth), _np(ego), _np(K), _np(splat), _np(index), grad_warped=_np(g_image),
                grad_depth=_np(g_depth), needs_image=False, needs_depth=need[i_depth], needs_pose=need[i_ego],
                options=ctx.options)
            grads[i_depth], grads[i_ego] = _t(gd), _t(gp)
        return tuple(grads)


class InstanceWiseReconstruct(torch.autograd.Function):
    """(pair, depth_1, depth_2, ego_pose_12, ego_pose_21, object_pose_0, object_pose_1) -> the 5
    fields of Reconstruction for direction 0, then for direction 1: stage B of the
    InstanceWiseSynthesis engine `pair` after InstanceWiseWarp (the depths and ego poses must be
    the tensors given to it). object_pose_d = P^k_{t->s} (B, N, 6) of direction d. The backward is
    InstanceWiseSynthesis.backward: gradients of both depths, ego poses and object poses, through
    both stages; valid_mask and propagated_masks have none."""

    @staticmethod
    def forward(ctx, pair, depth_1, depth_2, ego_pose_12, ego_pose_21, object_pose_0, object_pose_1):
        ctx.set_materialize_grads(False)
        pair.check("reconstruct")
        poses = (_np(object_pose_0), _np(object_pose_1))
        pair.engine.reconstruct(*poses)
        ctx.token = object()
        pair.stage_b = ctx.token
        ctx.pair, ctx.poses = pair, poses
        out = []
        for d in range(2):
            D = pair.engine.direction(d)
            out += [_t(D[k]) for k in _REC_FIELDS]
        ctx.save_for_backward(depth_1, depth_2, ego_pose_12, ego_pose_21, object_pose_0, object_pose_1)
        ctx.mark_non_differentiable(out[1], out[4], out[6], out[9])
        return tuple(out)

    @staticmethod
    def backward(ctx, *g):
        _ = ctx.saved_tensors  # raises if an input was modified in place since the forward
        need = ctx.needs_input_grad
        g_rec, g_inc, g_w = (_pair_arg(g[i], g[5 + i]) for i in (0, 2, 3))
        if not any(need[1:]) or (g_rec is None and g_inc is None and g_w is None):
            return (None,) * 7
        pair = ctx.pair
        pair.ensure(ctx.token, lambda: pair.engine.reconstruct(*ctx.poses))
        grads = pair.engine.backward(g_rec, g_inc, g_w)
        return (None,) + tuple(_t(a) if n else None for a, n in zip(grads, need[1:]))


class ObjectiveEvaluate(torch.autograd.Function):
    """(pair, depth_1, depth_2, ego_pose_12, ego_pose_21, object_pose_0, object_pose_1, height_prior)
    -> the 6 fields of ObjectiveTerms (0-d tensors): stage B and every term of eq. 1 on the
    Objective engine `pair` after InstanceWiseWarp. Only the total is differentiable; its backward
    is Objective.backward: gradients of both depths, ego poses, object poses and the height prior
    (a 0-d tensor)."""

    @staticmethod
    def forward(ctx, pair, depth_1, depth_2, ego_pose_12, ego_pose_21, object_pose_0, object_pose_1, height_prior):
        ctx.set_materialize_grads(False)
        pair.check("evaluate")
        args = (_np(object_pose_0), _np(object_pose_1), float(height_prior))
        terms = pair.engine.evaluate(*args)
        ctx.token = object()
        pair.stage_b = ctx.token
        ctx.pair, ctx.args = pair, args
        ctx.save_for_backward(depth_1, depth_2, ego_pose_12, ego_pose_21, object_pose_0, object_pose_1, height_prior)
        out = tuple(_scalar(terms[k], depth_1) for k in _TERM_FIELDS)
        ctx.mark_non_differentiable(*out[:-1])
        return out

    @staticmethod
    def backward(ctx, *g):
        saved = ctx.saved_tensors
        need = ctx.needs_input_grad
        g_total = g[-1]
        if g_total is None or not any(need[1:]):
            return (None,) * 8
        pair = ctx.pair
        pair.ensure(ctx.token, lambda: pair.engine.evaluate(*ctx.args))
        *grads, g_height = pair.engine.backward(float(g_total))
        height_prior = saved[-1]
        g_height = torch.tensor(g_height, dtype=height_prior.dtype).reshape(height_prior.shape) if need[7] else None
        return (None,) + tuple(_t(a) if n else None for a, n in zip(grads, need[1:7])) + (g_height,)


class _PairEngine:
    _engine = None

    def __init__(self, preset="paper", options=None, **overrides):
        self.options = resolve_options(preset, options, **overrides)
        self._pair = None

    def warp(self, image_1, image_2, depth_1, depth_2, masks_1, masks_2, ego_pose_12, ego_pose_21, K):
        """Stage A for both directions -> (WarpedFrame of direction 0, WarpedFrame of direction 1).
        Starts a new pair: a fresh engine, so that graphs of earlier warps stay valid."""
        frames = (image_1, image_2, depth_1, depth_2, masks_1, masks_2, ego_pose_12, ego_pose_21, K)
        for name, f in zip(_FRAME_NAMES, frames):
            if not isinstance(f, torch.Tensor):
                raise TypeError(f"insta_dm.torch.{type(self).__name__}.warp: '{name}' must be a torch.Tensor")
        self._pair = _Pair(self._engine(options=self.options), frames)
        out = InstanceWiseWarp.apply(self._pair, *frames)
        return WarpedFrame(*out[:6]), WarpedFrame(*out[6:])

    def _frames(self, fn):
        if self._pair is None:
            raise RuntimeError(f"insta_dm.torch.{type(self).__name__}.{fn}: call warp() first")
        f = self._pair.frames
        return f[2], f[3], f[6], f[7]  # depth_1, depth_2, ego_pose_12, ego_pose_21


class InstanceWiseSynthesis(_PairEngine):
    """The torch twin of insta_dm.InstanceWiseSynthesis (eq. 5-18, both directions; direction d
    synthesises frame 2-d from frame d+1): warp(...) then reconstruct(object_pose_0,
    object_pose_1), differentiable with respect to depth_1, depth_2, ego_pose_12, ego_pose_21 and
    the object poses (the engine's analytic backward; images, masks and K are data). Takes
    preset= / options= / keyword overrides like the functional forms."""

    _engine = _m.InstanceWiseSynthesis

    def reconstruct(self, object_pose_0, object_pose_1):
        """Stage B with P^k_{t->s} (B, N, 6) of each direction -> (Reconstruction of direction 0,
        Reconstruction of direction 1)."""
        out = InstanceWiseReconstruct.apply(self._pair, *self._frames("reconstruct"), object_pose_0, object_pose_1)
        return Reconstruction(*out[:5]), Reconstruction(*out[5:])


class Objective(_PairEngine):
    """The torch twin of insta_dm.Objective (eq. 1 for a pair, both directions): warp(...) (stage
    A; the Obj-PoseNet inputs are in the returned frames' warped_image), then
    evaluate(object_pose_0, object_pose_1, height_prior) -> ObjectiveTerms whose `total` is
    differentiable with respect to both depths, both ego poses, the object poses and the height
    prior (Objective.backward; gradients through the warped images, e.g. from the Obj-PoseNet,
    included). Weights and forms from the options."""

    _engine = _m.Objective

    def evaluate(self, object_pose_0, object_pose_1, height_prior):
        """Stage B with P^k_{t->s} (B, N, 6) of each direction and the height prior p_h (a float or a
        0-d tensor) -> ObjectiveTerms."""
        frames = self._frames("evaluate")
        if not isinstance(height_prior, torch.Tensor):
            height_prior = torch.tensor(float(height_prior), dtype=frames[0].dtype)
        out = ObjectiveEvaluate.apply(self._pair, *frames, object_pose_0, object_pose_1, height_prior)
        return ObjectiveTerms(*out)


def instance_wise_synthesis(image_1, image_2, depth_1, depth_2, masks_1, masks_2, ego_pose_12, ego_pose_21, K,
                            object_pose_0, object_pose_1, *, preset="paper", options=None, **overrides):
    """Both stages of InstanceWiseSynthesis in one call (object poses that do not depend on stage A)
    -> ((WarpedFrame, WarpedFrame), (Reconstruction, Reconstruction)), per direction."""
    syn = InstanceWiseSynthesis(preset, options, **overrides)
    warped = syn.warp(image_1, image_2, depth_1, depth_2, masks_1, masks_2, ego_pose_12, ego_pose_21, K)
    return warped, syn.reconstruct(object_pose_0, object_pose_1)


def objective(image_1, image_2, depth_1, depth_2, masks_1, masks_2, ego_pose_12, ego_pose_21, K, object_pose_0,
              object_pose_1, height_prior, *, preset="paper", options=None, **overrides):
    """The objective of eq. 1 in one call (object poses that do not depend on stage A) -> ObjectiveTerms."""
    obj = Objective(preset, options, **overrides)
    obj.warp(image_1, image_2, depth_1, depth_2, masks_1, masks_2, ego_pose_12, ego_pose_21, K)
    return obj.evaluate(object_pose_0, object_pose_1, height_prior)


# ---------------------------------------------------------------------------------------------
# The training objective over a sample scheme (insta_dm.TrainingObjective: the three-frame cyclic
# scheme of Fig. 5 by default), with the re-arranged Obj-PoseNet batch of §3.3.
#
# Two Functions share one numpy engine per warp (a _Pair of the engine and its frames):
#   TrainingObjectInputs   (depths, ego poses) -> Obj-PoseNet's input pairs (first, second); its
#                          backward carries their gradients through stage A (the intermediate
#                          frames) to the depths and ego poses;
#   TrainingEvaluate       (depths, ego poses, the network's motions, p_h) -> the terms; its backward
#                          is the engine's whole backward (stage B and A).
# By linearity the sum is the gradient of the whole method.

TrainingTerms = namedtuple("TrainingTerms", "reconstruction geometric smoothness translation height total")
TrainingTerms.__doc__ = """The unweighted terms of eq. 1 (means, docs/conventions.md) and the weighted total,
0-d tensors; only `total` is differentiable."""


class TrainingObjectInputs(torch.autograd.Function):
    """(sample, F, D, *depths, *ego_poses) -> (first, second), Obj-PoseNet's input pairs (eq. 9) of
    the re-arranged instances; gradients to the depths and ego poses through stage A."""

    @staticmethod
    def forward(ctx, sample, F, D, *tensors):
        ctx.set_materialize_grads(False)
        ctx.sample, ctx.F, ctx.D = sample, F, D
        first, second = sample.engine.object_inputs()
        return torch.from_numpy(first), torch.from_numpy(second)

    @staticmethod
    def backward(ctx, g_first, g_second):
        if g_first is None and g_second is None:
            return (None,) * (3 + ctx.F + ctx.D)
        ctx.sample.check("backward")
        depths, egos = ctx.sample.engine.object_inputs_backward(_np(g_first), _np(g_second))
        return (None, None, None) + tuple(_t(a) for a in depths) + tuple(_t(a) for a in egos)


class TrainingEvaluate(torch.autograd.Function):
    """(sample, F, D, *depths, *ego_poses, motion, height_prior) -> the 6 fields of TrainingTerms:
    stage B from the network's motions (total, 6) and every term; the backward of the total is the
    engine's (to the depths, ego poses, motions (normalised per instance when configured) and p_h)."""

    @staticmethod
    def forward(ctx, sample, F, D, *tensors):
        ctx.set_materialize_grads(False)
        sample.check("evaluate")
        motion, height_prior = tensors[F + D], tensors[F + D + 1]
        args = (_np(motion), float(height_prior))
        terms = sample.engine.evaluate(*args)
        ctx.token = object()
        sample.stage_b = ctx.token
        ctx.sample, ctx.args, ctx.F, ctx.D = sample, args, F, D
        ctx.height_prior = height_prior
        out = tuple(_scalar(terms[k], tensors[0]) for k in TrainingTerms._fields)
        ctx.mark_non_differentiable(*out[:-1])
        return out

    @staticmethod
    def backward(ctx, *g):
        g_total = g[-1]
        if g_total is None:
            return (None,) * (3 + ctx.F + ctx.D + 2)
        sample = ctx.sample
        sample.ensure(ctx.token, lambda: sample.engine.evaluate(*ctx.args))
        depths, egos, g_motion, g_ph = sample.engine.backward(float(g_total))
        ph = ctx.height_prior
        return ((None, None, None) + tuple(_t(a) for a in depths) + tuple(_t(a) for a in egos) +
                (_t(g_motion), torch.tensor(g_ph, dtype=ph.dtype).reshape(ph.shape)))


class TrainingObjective:
    """The torch twin of insta_dm.TrainingObjective (eq. 1 over the three-frame cyclic scheme of
    Fig. 5 by default, with the re-arranged Obj-PoseNet batch of §3.3)::

        obj = idt.TrainingObjective(variant="full", input_mean=0.45, input_std=0.225)
        first, second = obj.warp(images, depths, masks, ego_poses, K)   # lists per frame / direction
        terms = obj.evaluate(obj_posenet(first, second), height_prior)
        terms.total.backward()

    Differentiable with respect to the depths, the ego poses (P^0_{t->s} per direction), the motions
    (through the network, to its inputs and on through stage A) and p_h; images, masks and K are data.
    Takes the numpy class's keywords (preset=, options=, variant=, scheme=, object_order=, ...)."""

    def __init__(self, **kwargs):
        self._kwargs = kwargs
        self._sample = None
        self.engine = None

    def warp(self, images, depths, masks, ego_poses, K):
        """Stage A of every direction -> (first, second), the Obj-PoseNet input pairs. Starts a new
        sample: a fresh engine, so that graphs of earlier warps stay valid."""
        frames = list(images) + list(depths) + list(masks) + list(ego_poses) + [K]
        for f in frames:
            if not isinstance(f, torch.Tensor):
                raise TypeError("insta_dm.torch.TrainingObjective.warp: every input must be a torch.Tensor")
        self.engine = _m.TrainingObjective(**self._kwargs)
        self.engine.warp([_np(t) for t in images], [_np(t) for t in depths], [_np(t) for t in masks],
                         [_np(t) for t in ego_poses], _np(K))
        F, D = len(depths), len(ego_poses)
        names = ([f"images[{f}]" for f in range(F)] + [f"depths[{f}]" for f in range(F)] +
                 [f"masks[{f}]" for f in range(F)] + [f"ego_poses[{d}]" for d in range(D)] + ["K"])
        self._sample = _Pair(self.engine, frames, names)
        self._tensors = (list(depths), list(ego_poses))
        return TrainingObjectInputs.apply(self._sample, F, D, *depths, *ego_poses)

    def instances(self):
        """The re-arranged instances of the last warp (insta_dm.TrainingObjective.instances)."""
        if self.engine is None:
            raise RuntimeError("insta_dm.torch.TrainingObjective.instances: call warp() first")
        return self.engine.instances()

    def evaluate(self, motion, height_prior):
        """Stage B from the network's outputs (total, 6) and p_h (a float or a 0-d tensor) -> TrainingTerms."""
        if self._sample is None:
            raise RuntimeError("insta_dm.torch.TrainingObjective.evaluate: call warp() first")
        depths, egos = self._tensors
        if not isinstance(height_prior, torch.Tensor):
            height_prior = torch.tensor(float(height_prior), dtype=depths[0].dtype)
        out = TrainingEvaluate.apply(self._sample, len(depths), len(egos), *depths, *egos, motion, height_prior)
        return TrainingTerms(*out)
