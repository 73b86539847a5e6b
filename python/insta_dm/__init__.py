"""insta_dm: the geometry and losses of "Instance-wise Depth and Motion Learning from Monocular
Videos" (Lee, Im, Lin, Kweon) with analytic derivatives, from Python.

Arrays are numpy float32 or float64 arrays in the (B, C, H, W) layout of docs/conventions.md
(C-contiguous or any strided view: nothing is copied); the dtype of a call's first array is the
call's dtype, every other array must have it. Outputs are new numpy arrays of that dtype.

Every function takes ``preset="paper"`` (default) or ``preset="reference"`` (the released code's
conventions), or ``options=insta_dm.Options(...)``, plus keyword overrides of single options::

    warped, valid, z = insta_dm.inverse_warp(img, depth, pose, K, padding="border")
    fw = insta_dm.forward_warp(img, depth, pose, K, alpha=3, preset="reference")
    insta_dm.options(preset="reference", upsample=2)   # the resolved options, as a dict

Each dense operation has a ``*_backward`` (the library's analytic backward); ``insta_dm.torch``
wraps forward and backward as ``torch.autograd.Function`` s. Errors from the library (bad shapes,
non-finite intrinsics, ...) are raised as ValueError with the library's message.
``insta_dm.set_num_threads(n)`` sets the OpenMP threads of the library's loops.
"""
from ._insta_dm import (  # noqa: F401
    InstanceBatch,
    InstanceWiseSynthesis,
    Objective,
    Options,
    TrainingObjective,
    __version__,
    apply_mask,
    background_mask,
    depth_inconsistency,
    depth_inconsistency_backward,
    euler2mat,
    forward_warp,
    forward_warp_backward,
    gather_instances,
    geometric_consistency_loss,
    geometric_consistency_loss_backward,
    get_num_threads,
    has_openmp,
    height_loss,
    height_loss_backward,
    instance_images,
    instance_images_backward,
    instance_reconstruction,
    instance_reconstruction_backward,
    inverse_warp,
    inverse_warp_backward,
    mat2euler,
    max_num_threads,
    options,
    photometric_error,
    photometric_error_backward,
    pose_compose,
    pose_inverse,
    pose_mat2vec,
    pose_vec2mat,
    reconstruction_loss,
    reconstruction_loss_backward,
    round_masks,
    scatter_instances,
    select_instances,
    scale_intrinsics,
    set_num_threads,
    smoothness_loss,
    smoothness_loss_backward,
    smoothness_loss_and_backward,
    ssim,
    ssim_backward,
    translation_prior_loss,
    translation_prior_loss_backward,
    upsample_intrinsics,
)
from ._insta_dm import evaluation  # noqa: F401  (depth metrics, ATE, RPE: python/src/eval.cpp)
from ._insta_dm import tracking  # noqa: F401  (auto-annotation, RLE, MOTS measures)

__all__ = [name for name in dir() if not name.startswith("_")] + ["__version__"]


def __getattr__(name):
    # `insta_dm.torch` is imported on first use only: importing torch takes seconds.
    if name == "torch":
        import importlib

        return importlib.import_module(".torch", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
