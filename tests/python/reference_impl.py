"""A plain PyTorch implementation of insta_dm's formulas, written from the paper ("Instance-wise
Depth and Motion Learning from Monocular Videos", section 3) and docs/conventions.md, independently
of the C++ code: the parity suite compares the bindings (outputs, and the library's analytic
backward) with these functions (outputs, and torch autograd through them).

Everything is a straightforward tensor program: back-projection with K^-1, rotation matrices
built as Rx Ry Rz, projection with the Z clamp, torch's grid_sample (align_corners=True, the
reference code's normalisation 2 u / (W - 1) - 1) for bilinear sampling, a scatter-based z-buffer
for forward warping, avg_pool2d + ReflectionPad2d for SSIM. Options are the dicts returned by
insta_dm.options(...), so that a test states its conventions once.
"""
import math

import torch
import torch.nn.functional as F

# ---------------------------------------------------------------------------------------------
# Rotations and poses (docs/conventions.md, "Poses")


def euler2mat(angle):
    """(B, 3) Euler angles -> (B, 3, 3) rotation matrices R = Rx Ry Rz."""
    x, y, z = angle[:, 0], angle[:, 1], angle[:, 2]
    zero, one = torch.zeros_like(x), torch.ones_like(x)
    cx, sx, cy, sy, cz, sz = torch.cos(x), torch.sin(x), torch.cos(y), torch.sin(y), torch.cos(z), torch.sin(z)
    Rx = torch.stack([one, zero, zero, zero, cx, -sx, zero, sx, cx], 1).view(-1, 3, 3)
    Ry = torch.stack([cy, zero, sy, zero, one, zero, -sy, zero, cy], 1).view(-1, 3, 3)
    Rz = torch.stack([cz, -sz, zero, sz, cz, zero, zero, zero, one], 1).view(-1, 3, 3)
    return Rx @ Ry @ Rz


def pose_vec2mat(pose):
    """(B, 6) -> (B, 3, 4) [R | t]."""
    return torch.cat([euler2mat(pose[:, 3:]), pose[:, :3, None]], dim=2)


def mat2euler(R):
    """The inverse of euler2mat (R = Rx Ry Rz, away from gimbal lock): (B, 3, 3) -> (B, 3).
    R02 = sin ry, R12 = -sin rx cos ry, R22 = cos rx cos ry, R01 = -cos ry sin rz, R00 = cos ry cos rz."""
    cy = torch.sqrt(R[:, 0, 0] ** 2 + R[:, 0, 1] ** 2)
    ry = torch.atan2(R[:, 0, 2], cy)
    rx = torch.atan2(-R[:, 1, 2], R[:, 2, 2])
    rz = torch.atan2(-R[:, 0, 1], R[:, 0, 0])
    return torch.stack([rx, ry, rz], 1)


def pose_inverse(pose):
    """P_{b->a} from P_{a->b}: [-R^T t, mat2euler(R^T)]."""
    Rt = euler2mat(pose[:, 3:]).transpose(1, 2)
    t = -(Rt @ pose[:, :3, None])[:, :, 0]
    return torch.cat([t, mat2euler(Rt)], 1)


def upsample_intrinsics(K, alpha, convention):
    """Paper eq. 4: f' = alpha f; c' = alpha c + (alpha - 1) / 2 ("exact", centre-aligned pixels) or
    alpha c ("reference")."""
    S = torch.tensor([[alpha, 0, alpha], [0, alpha, alpha], [0, 0, 1]], dtype=K.dtype)
    Ku = K * S
    if convention == "exact":
        Ku = Ku + torch.tensor([[0, 0, (alpha - 1) / 2], [0, 0, (alpha - 1) / 2], [0, 0, 0]], dtype=K.dtype)
    return Ku


def batch_K(K, B):
    return K.expand(B, 3, 3) if K.dim() == 2 else K


# ---------------------------------------------------------------------------------------------
# Projection and sampling


def pixel_grid(H, W, dtype):
    """(3, H*W) homogeneous pixel centres [u, v, 1] (pixel (u, v) centred at integers)."""
    v, u = torch.meshgrid(torch.arange(H, dtype=dtype), torch.arange(W, dtype=dtype), indexing="ij")
    return torch.stack([u, v, torch.ones_like(u)]).reshape(3, H * W)


def reproject(depth, pose, K_src, K_dst, min_depth):
    """For every pixel p of a (h, w) grid with intrinsics K_src and depth d (B, 1, h, w):
    P = K_dst (R d K_src^-1 p + t); Z = max(P_z, min_depth) (constant where clamped); (u, v) = P_xy / Z.
    Returns u, v, Z (B, h, w) and the unclamped P_z."""
    B, _, h, w = depth.shape
    p = pixel_grid(h, w, depth.dtype)
    X = torch.linalg.inv(K_src) @ p * depth.reshape(B, 1, h * w)  # (B, 3, hw)
    P = pose_vec2mat(pose)
    Y = P[:, :, :3] @ X + P[:, :, 3:]
    Pc = K_dst @ Y
    Pz = Pc[:, 2]
    Z = torch.where(Pz < min_depth, torch.full_like(Pz, min_depth), Pz)
    u, v = Pc[:, 0] / Z, Pc[:, 1] / Z
    return u.view(B, h, w), v.view(B, h, w), Z.view(B, h, w), Pz.view(B, h, w)


def bilinear_sample(img, u, v, padding):
    """img (B, C, H, W) sampled at pixel coordinates (u, v) (B, h, w) with grid_sample,
    align_corners=True, normalised as the reference code does."""
    H, W = img.shape[2:]
    grid = torch.stack([2 * u / (W - 1) - 1, 2 * v / (H - 1) - 1], dim=3)
    return F.grid_sample(img, grid, mode="bilinear", padding_mode=padding, align_corners=True)


def inverse_warp(image, depth, pose, K, ref=None, opt=None):
    """Paper eq. 2: warped = I_s(p_s), p_s ~ K P_{t->s} D_t K^-1 p_t; valid where p_s lies in
    [0, W-1] x [0, H-1]; computed depth D^sc = Z; sampled = ref(p_s). -> (warped, valid, Z, sampled)."""
    B, _, H, W = image.shape
    K = batch_K(K, B)
    u, v, Z, _ = reproject(depth, pose, K, K, opt["min_depth"])
    warped = bilinear_sample(image, u, v, opt["padding"])
    valid = ((u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)).to(image.dtype).unsqueeze(1)
    sampled = bilinear_sample(ref, u, v, opt["padding"]) if ref is not None else None
    return warped, valid, Z.unsqueeze(1), sampled


def sample_coordinates(depth, pose, K, opt):
    """(u, v) of inverse_warp, detached: what the tests keep away from integers."""
    with torch.no_grad():
        u, v, _, _ = reproject(depth, pose, batch_K(K, depth.shape[0]), batch_K(K, depth.shape[0]), opt["min_depth"])
    return u, v


def distance_to_integer(x):
    return (x - torch.round(x)).abs()


# ---------------------------------------------------------------------------------------------
# Forward warp (eq. 3-4)


def _ambiguity(u, v, keep, boundary, key, best, target, is_best, opt, H, W, eps, key_eps):
    """Target pixels whose winner could change under rounding errors: a candidate sub-pixel within
    eps of a rounding boundary (marking every pixel it could land in), or a runner-up key within a
    relative key_eps of the winner's."""
    with torch.no_grad():
        B = u.shape[0]
        unstable = torch.zeros(B, H * W + 1, dtype=torch.float64)
        dump = torch.full_like(target, H * W)
        near = keep & (boundary < eps)
        for dx in (-1, 0, 1):  # the pixels an unstable sub-pixel could land in
            for dy in (-1, 0, 1):
                if opt["splat_rounding"] == "nearest":
                    xa, ya = torch.floor(u + 0.5 + dx * eps), torch.floor(v + 0.5 + dy * eps)
                else:
                    xa, ya = torch.trunc(u + dx * eps), torch.trunc(v + dy * eps)
                ok = near & (xa >= 0) & (xa < W) & (ya >= 0) & (ya < H)
                t = torch.where(ok, ya.clamp(0, H - 1).long() * W + xa.clamp(0, W - 1).long(), dump)
                unstable.scatter_reduce_(1, t, ok.double(), reduce="amax")
        close = keep & ~is_best & (key > best.gather(1, target) * (1 - key_eps))
        unstable.scatter_reduce_(1, torch.where(close, target, dump), close.double(), reduce="amax")
        return (unstable > 0)[:, : H * W].view(B, 1, H, W)


def forward_warp(image, depth, pose, K, masks=None, opt=None, eps=None, ambiguity=True):
    """Paper eq. 3-4: the source depth is upsampled by alpha (nearest), K with it (eq. 4); every
    sub-pixel is back-projected, moved by P_{s->t}, projected with K and splatted to an integer
    pixel (nearest: floor(u + 1/2); truncate: toward zero, as `.long()`); points with Z <= min_depth
    or outside the view are dropped; the nearest surface wins (largest float32 1/Z, ties to the
    lowest sub-pixel index). Image values: the winner's (splat) or an inverse warp of the source
    with the splatted depth and the inverse pose (inverse_resample; valid = fw * iw).
    Returns dict(warped, depth, valid, source_index, masks, unstable): `unstable` (B, 1, H, W)
    marks target pixels whose winner could change under rounding errors of size eps (sub-pixels
    within eps of a rounding boundary, z-buffer keys within a relative eps of each other); with
    ambiguity=False it is not computed (None), as in a plain implementation (bench/bench_python.py)."""
    B, C, H, W = image.shape
    K = batch_K(K, B)
    alpha = opt["upsample"]
    if opt["detach_forward_warp"]:
        depth, pose = depth.detach(), pose.detach()
    if eps is None:  # (pixels, relative 1/Z): generous bounds on the two implementations' rounding
        eps = (2e-4, 1e-5) if image.dtype == torch.float32 else (1e-8, 1e-12)
    eps, key_eps = eps
    Ku = upsample_intrinsics(K, alpha, opt["intrinsics"])
    d_up = depth.repeat_interleave(alpha, 2).repeat_interleave(alpha, 3)
    Hu, Wu = alpha * H, alpha * W
    u, v, Z, Pz = reproject(d_up, pose, Ku, K, opt["min_depth"])
    u, v, Z, Pz = u.reshape(B, -1), v.reshape(B, -1), Z.reshape(B, -1), Pz.reshape(B, -1)
    with torch.no_grad():
        finite = torch.isfinite(u) & torch.isfinite(v)
        front = (Pz >= opt["min_depth"]) & (Z > opt["min_depth"])
        if opt["splat_rounding"] == "nearest":
            inside = (u >= -0.5) & (u < W - 0.5) & (v >= -0.5) & (v < H - 0.5)
            xt, yt = torch.floor(u + 0.5), torch.floor(v + 0.5)
            boundary = torch.minimum(distance_to_integer(u + 0.5), distance_to_integer(v + 0.5))
        else:
            inside = (u > -1) & (u < W) & (v > -1) & (v < H)
            xt, yt = torch.trunc(u), torch.trunc(v)
            boundary = torch.minimum(distance_to_integer(u), distance_to_integer(v))
        keep = finite & front & inside
        xt = torch.where(keep, xt, torch.zeros_like(xt)).long().clamp(0, W - 1)
        yt = torch.where(keep, yt, torch.zeros_like(yt)).long().clamp(0, H - 1)
        target = torch.where(keep, yt * W + xt, torch.full_like(xt, H * W))  # H*W: the dump slot
        key = (1.0 / Z).float()  # the z-buffer compares float32 1/Z
        key = torch.where(keep, key, torch.full_like(key, -1.0))
        best = torch.full((B, H * W + 1), -1.0, dtype=torch.float32).scatter_reduce(
            1, target, key, reduce="amax", include_self=True)
        index = torch.arange(Hu * Wu).expand(B, -1)
        is_best = keep & (key == best.gather(1, target))
        big = Hu * Wu
        winner = torch.full((B, H * W + 1), big, dtype=torch.long).scatter_reduce(
            1, target, torch.where(is_best, index, torch.full_like(index, big)), reduce="amin", include_self=True)
        winner = winner[:, : H * W]
        has = winner < big
    unstable = None
    if ambiguity:
        unstable = _ambiguity(u, v, keep, boundary, key, best, target, is_best, opt, H, W, eps, key_eps)
    wi = winner.clamp(max=big - 1)
    depth_out = torch.where(has, Z.gather(1, wi), torch.zeros_like(wi, dtype=Z.dtype)).view(B, 1, H, W)
    fw_valid = has.to(image.dtype).view(B, 1, H, W)
    src = (wi // Wu // alpha) * W + (wi % Wu) // alpha  # the source pixel of each winner
    source_index = torch.where(has, winner, torch.full_like(winner, -1)).to(torch.int32).view(B, 1, H, W)
    out = dict(depth=depth_out, source_index=source_index, unstable=unstable)
    if opt["forward_image"] == "splat":
        gather = lambda x: torch.where(  # noqa: E731
            has[:, None], x.reshape(B, x.shape[1], H * W).gather(2, src[:, None].expand(-1, x.shape[1], -1)),
            torch.zeros((), dtype=x.dtype)).view(B, x.shape[1], H, W)
        out["warped"] = gather(image)
        out["valid"] = fw_valid
        out["masks"] = gather(masks) if masks is not None else None
    else:
        warped, iw_valid, _, sampled = inverse_warp(image, depth_out, pose_inverse(pose), K, masks, opt)
        out["warped"] = warped
        out["valid"] = fw_valid * iw_valid
        out["masks"] = sampled
    return out


# ---------------------------------------------------------------------------------------------
# Masks (eq. 5, 13) and instance-wise reconstruction (eq. 10-18)


def background_mask(m1, m2):
    """Eq. 5: 1 where no instance of either frame is (a mask pixel counts when >= 0.5)."""
    anyk = torch.cat([m1, m2], 1) >= 0.5
    return (~anyk.any(1, keepdim=True)).to(m1.dtype)


def round_mask(x, rounding):
    """Eq. 13: "round up" (ceil) or torch.round (half to even)."""
    return torch.ceil(x) if rounding == "ceil" else torch.round(x)


def dd(a, b):
    """|a - b| / (a + b) of eq. 15-16; 1 (no gradient) where a + b <= 0."""
    s = a + b
    pos = s > 0
    return torch.where(pos, (a - b).abs() / torch.where(pos, s, torch.ones_like(s)), torch.ones_like(s))


def instance_reconstruction(source_image, source_depth, target_depth, background, ego_pose, warped_image,
                            warped_depth, warped_masks, object_pose, K, opt):
    """Eq. 10-18 for one direction s -> t. Returns (reconstruction, valid_mask, inconsistency, weight,
    propagated_masks, coords) with coords the list of (u, v) sample points (background, then each
    instance) for the tests' stability masks."""
    B, C, H, W = source_image.shape
    N = warped_masks.shape[1]
    K = batch_K(K, B)
    pad, md = opt["padding"], opt["min_depth"]
    u, v, Z, _ = reproject(target_depth, ego_pose, K, K, md)
    M0 = background
    rec = M0 * bilinear_sample(source_image, u, v, pad)
    incons = M0 * dd(bilinear_sample(source_depth, u, v, pad), Z.unsqueeze(1))
    valid = M0.clone()
    if opt["background_validity"] == "in_view":
        in_view = (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
        valid = torch.where(in_view.unsqueeze(1), valid, torch.zeros_like(valid))
    coords = [(u.detach(), v.detach())]
    masks = []
    for k in range(N):
        pk = object_pose[:, k]
        if opt["object_motion"] == "translation_only":
            pk = torch.cat([pk[:, :3], ego_pose[:, 3:]], 1)
        uk, vk, Zk, _ = reproject(target_depth, pk, K, K, md)
        coords.append((uk.detach(), vk.detach()))
        Mk = warped_masks[:, k : k + 1]
        rec = rec + bilinear_sample(Mk * warped_image, uk, vk, pad)
        mk = round_mask(bilinear_sample(Mk, uk, vk, pad), opt["mask_rounding"]).detach()
        masks.append(mk)
        valid = valid + mk
        incons = incons + mk * dd(bilinear_sample(warped_depth, uk, vk, pad), Zk.unsqueeze(1))
    weight = (1 - incons) * valid
    prop = torch.cat(masks, 1) if masks else torch.zeros(B, 0, H, W, dtype=source_image.dtype)
    return rec, valid, incons, weight, prop, coords


# ---------------------------------------------------------------------------------------------
# SSIM and the loss terms (eq. 19-23)


def ssim(x, y, c1=0.01 ** 2, c2=0.03 ** 2):
    """SSIM with a 3x3 box filter over reflection-padded images (the reference code's)."""
    pad = torch.nn.ReflectionPad2d(1)
    x, y = pad(x), pad(y)
    mu_x, mu_y = F.avg_pool2d(x, 3, 1), F.avg_pool2d(y, 3, 1)
    s_xx = F.avg_pool2d(x * x, 3, 1) - mu_x ** 2
    s_yy = F.avg_pool2d(y * y, 3, 1) - mu_y ** 2
    s_xy = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    return ((2 * mu_x * mu_y + c1) * (2 * s_xy + c2)) / ((mu_x ** 2 + mu_y ** 2 + c1) * (s_xx + s_yy + c2))


def photometric_error(target, synthesized, opt):
    """Eq. 19's per-pixel term, mean over channels: paper (1 - g) |I - I^| + g (1 - SSIM);
    reference 0.85 clamp((1 - SSIM) / 2, 0, 1) + 0.15 clamp(|I - I^|, 0, 1)."""
    s = ssim(target, synthesized)
    l1 = (target - synthesized).abs()
    if opt["photometric"] == "paper":
        g = opt["ssim_gamma"]
        pe = (1 - g) * l1 + g * (1 - s)
    else:
        pe = 0.85 * ((1 - s) / 2).clamp(0, 1) + 0.15 * l1.clamp(0, 1)
    return pe.mean(1, keepdim=True)


def masked_mean(value, weight, norm):
    total = norm.sum()
    return (weight * value).sum() / total if total > 0 else (weight * value).sum() * 0


def reconstruction_loss(target, synthesized, weight, valid, opt):
    """L_r = sum(E V pe) / sum(E M), eq. 19 (0 for an empty mask). E = 1, except with the window
    support and an SSIM term in pe: E(x) = 1 when M > 0 on the 3x3 window of x inside the image."""
    uses_ssim = opt["photometric"] == "reference" or opt["ssim_gamma"] > 0
    if opt["reconstruction_support"] == "window" and uses_ssim:
        # max_pool2d pads with -inf, so pixels outside the image never count as invalid
        E = 1 - F.max_pool2d((valid <= 0).to(valid.dtype), 3, 1, 1)
        weight, valid = weight * E, valid * E
    return masked_mean(photometric_error(target, synthesized, opt), weight, valid)


def depth_inconsistency(a, b, mask=None):
    """D^diff = M clamp(|a - b| / (a + b), 0, 1), eq. 15-16."""
    q = ((a - b).abs() / (a + b)).clamp(0, 1)
    if mask is None:
        return q
    return torch.where(mask != 0, mask * q, torch.zeros_like(q))


def geometric_consistency_loss(ddiff, mask):
    """L_g = sum(M D^diff) / sum(M), eq. 20."""
    return masked_mean(ddiff, mask, mask)


def smoothness_loss(depth, image, opt):
    """L_s, eq. 21, with edge weights exp(-mean_c |grad I|) and backward differences (first row /
    column without a term), as a mean over B H W: paper sum of squares of w grad D; reference
    sum of w |grad D'|, D' = D / (mean D + 1e-7) per image."""
    B, _, H, W = depth.shape
    if opt["smoothness"] == "reference":
        depth = depth / (depth.mean((1, 2, 3), keepdim=True) + 1e-7)
    dx, dy = depth[..., :, 1:] - depth[..., :, :-1], depth[..., 1:, :] - depth[..., :-1, :]
    wx = torch.exp(-(image[..., :, 1:] - image[..., :, :-1]).abs().mean(1, keepdim=True))
    wy = torch.exp(-(image[..., 1:, :] - image[..., :-1, :]).abs().mean(1, keepdim=True))
    if opt["smoothness"] == "paper":
        total = ((wx * dx) ** 2).sum() + ((wy * dy) ** 2).sum()
    else:
        total = (wx * dx.abs()).sum() + (wy * dy.abs()).sum()
    return total / (B * H * W)


def backproject(depth, K):
    """X = D K^-1 [u, v, 1] (B, 3, H*W)."""
    B, _, H, W = depth.shape
    return torch.linalg.inv(batch_K(K, B)) @ pixel_grid(H, W, depth.dtype) * depth.reshape(B, 1, H * W)


def translation_prior_loss(translation, target_depth, target_masks, warped_depth, warped_masks, K, opt):
    """L_t, eq. 22: sum over valid instances of |t^k - t_p^k|_1, t_p^k = mean over M_fw^k of X_fw -
    mean over M_t^k of X_t (mask-weighted means of back-projected points): the mean motion of the
    object's points from the target to the warped frame, the orientation of P^k_{t->s}."""
    B, N = translation.shape[:2]
    Xt, Xw = backproject(target_depth, K), backproject(warped_depth, K)
    Mt, Mw = target_masks.reshape(B, N, -1), warped_masks.reshape(B, N, -1)
    St, Sw = Mt.sum(2), Mw.sum(2)
    valid = (St > 0) & (Sw > 0)
    one = torch.ones_like(St)
    mt = (Mt[:, :, None] * Xt[:, None]).sum(3) / torch.where(valid, St, one)[..., None]
    mw = (Mw[:, :, None] * Xw[:, None]).sum(3) / torch.where(valid, Sw, one)[..., None]
    tp = mw - mt
    if opt["translation_prior_constant"]:
        tp = tp.detach()
    err = (translation - tp).abs().sum(2)
    return torch.where(valid, err, torch.zeros_like(err)).sum()


def translation_prior_count(target_masks, warped_masks):
    """The number of instances L_t counts: both masks have a positive sum."""
    B, N = target_masks.shape[:2]
    return int(((target_masks.reshape(B, N, -1).sum(2) > 0) & (warped_masks.reshape(B, N, -1).sum(2) > 0)).sum())


def height_loss(depth, masks, K, height_prior, opt, with_count=False):
    """L_h, eq. 23 in the reference's per-instance form: mean over valid instances of
    |D_obj^k - f_y p_h / h_k| / mean(D_b); h_k from the rows the mask spans (max row - min row,
    + 1 unless opt["pixel_height"] is the reference's "max_minus_min")."""
    pixel_height = opt["pixel_height"]
    B, N, H, W = masks.shape
    K = batch_K(K, B)
    mean_d = depth.mean((1, 2, 3))
    if opt["height_detach_mean_depth"]:
        mean_d = mean_d.detach()
    terms = []
    for b in range(B):
        for k in range(N):
            m = masks[b, k]
            S = m.sum()
            rows = torch.nonzero((m > 0).any(1)).flatten()
            if rows.numel() == 0:
                continue
            h = float(rows.max() - rows.min()) + (1.0 if pixel_height == "rows_spanned" else 0.0)
            if not (S > 0 and h > 0):
                continue
            d_obj = (m * depth[b, 0]).sum() / S
            if not (d_obj > 0 and mean_d[b] > 0):
                continue
            terms.append((d_obj - K[b, 1, 1] * height_prior / h).abs() / mean_d[b])
    loss = torch.stack(terms).mean() if terms else depth.sum() * 0 + height_prior * 0
    return (loss, len(terms)) if with_count else loss


def objective(images, depths, masks, egos, objs, K, p_h, opt, eps=None, ambiguity=True):
    """Paper eq. 1 for a pair of frames (objective.hpp's Objective): for both directions d (source
    d, target 1 - d) the forward warp (stage A), mask rounding, instance-wise reconstruction
    (stage B) and the five terms, each a mean (L_r, L_g over the two directions, L_s over the two
    frames, L_t and L_h over the instances they count). images, depths, masks, egos
    (P_{1->2}, P_{2->1}), objs (the object motions of each direction): lists of two.
    Returns (terms, total, directions) with directions a list of (source, forward warp dict,
    rounded warped masks, stage B's sample coordinates) for a caller's stability checks."""
    terms = dict(reconstruction=0, geometric=0, smoothness=0, translation=0, height=0)
    t_count, h_count = 0, 0
    directions = []
    for d in range(2):
        src, tgt = d, 1 - d
        bg = background_mask(masks[0], masks[1])
        fw = forward_warp(images[src], depths[src], egos[src], K, masks[src], opt, eps=eps, ambiguity=ambiguity)
        wm = round_mask(fw["masks"], opt["mask_rounding"]).detach()
        rec, valid, incons, weight, prop, coords = instance_reconstruction(
            images[src], depths[src], depths[tgt], bg, egos[tgt], fw["warped"], fw["depth"], wm, objs[d], K, opt)
        directions.append((src, fw, wm, coords))
        terms["reconstruction"] = terms["reconstruction"] + reconstruction_loss(images[tgt], rec, weight, valid, opt) / 2
        # L_g's pixels (Options::geometric_support): M^, or M^ M^0 (the background in both frames)
        lg_mask = valid * bg if opt["geometric_support"] == "background" else valid
        terms["geometric"] = terms["geometric"] + geometric_consistency_loss(incons, lg_mask) / 2
        terms["smoothness"] = terms["smoothness"] + smoothness_loss(depths[d], images[d], opt) / 2
        # L_t: t(P^k_{t->s}) against t_p = mean X_fw - mean X_t
        terms["translation"] = terms["translation"] + translation_prior_loss(
            objs[d][..., :3], depths[tgt], masks[tgt], fw["depth"], wm, K, opt)
        t_count += translation_prior_count(wm, masks[tgt])
        h, n = height_loss(depths[d], masks[d], K, p_h, opt, with_count=True)
        terms["height"] = terms["height"] + h * n
        h_count += n
    total = finish_terms(terms, t_count, h_count, opt)
    return terms, total, directions


def finish_terms(terms, t_count, h_count, opt):
    """L_t and L_h as means over their valid instances (from sums), then the weighted total of eq. 1."""
    terms["translation"] = terms["translation"] / max(t_count, 1)
    terms["height"] = terms["height"] / max(h_count, 1)
    w = opt["weights"]
    return sum(w[k] * v for k, v in terms.items())


PI = math.pi
