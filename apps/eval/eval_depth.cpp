// insta_dm_eval_depth: single-view depth metrics (insta_dm/eval/depth.hpp) of a folder of predicted
// depth (or disparity) .npy files against ground-truth .npy files of the same names, with optional
// subset masks; a table on stdout, a JSON file. See README.md in this folder.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <map>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>

#include <insta_dm/eval/depth.hpp>
#include <insta_dm/io/npy.hpp>
#include <insta_dm/resize.hpp>

namespace fs = std::filesystem;
using namespace insta_dm;

namespace {

[[noreturn]] void bad(const std::string& m) { throw std::invalid_argument(m); }

/// A (H, W) or (1, H, W) array of a .npy file as float64, shape (H, W).
Tensor<double, 2> read_map(const std::string& path) {
  const io::NpyArray<double> a = io::read_npy_converted<double>(path);
  std::vector<Index> s = a.shape;
  if (s.size() == 3 && s[0] == 1) s.erase(s.begin());
  if (s.size() != 2 || s[0] < 1 || s[1] < 1) {
    std::string sh;
    for (Index v : a.shape) sh += (sh.empty() ? "" : ", ") + std::to_string(v);
    bad("'" + path + "' has shape (" + sh + "), expected (H, W) or (1, H, W)");
  }
  Tensor<double, 2> t({s[0], s[1]});
  std::copy(a.data.begin(), a.data.end(), t.data());
  return t;
}

/// The prediction at the ground truth's size: bilinear with centre-aligned pixels (insta_dm/resize.hpp;
/// OpenCV's INTER_LINEAR, which SfMLearner's eval_depth.py uses).
Tensor<double, 2> resize(const Tensor<double, 2>& in, Index h, Index w) {
  const Index H = in.shape()[0], W = in.shape()[1];
  if (H == h && W == w) return in;
  const Tensor<double, 3> r = resize_image<double>(TensorView<const double, 3>(in.data(), {1, H, W}), h, w, ResizeFilter::bilinear);
  Tensor<double, 2> out({h, w});
  std::copy(r.data(), r.data() + r.numel(), out.data());
  return out;
}

std::vector<std::string> npy_names(const std::string& dir, const char* what) {
  if (!fs::is_directory(dir)) bad(std::string(what) + " '" + dir + "' is not a folder");
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(dir))
    if (e.is_regular_file() && e.path().extension() == ".npy") names.push_back(e.path().filename().string());
  std::sort(names.begin(), names.end());
  return names;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"insta_dm_eval_depth: depth metrics (AbsRel, SqRel, RMSE, RMSE log, delta < 1.25^k) of predicted "
               "depth .npy files against ground truth, the KITTI Eigen protocol by default"};
  std::string pred_dir, gt_dir, json, scaling = "median", crop = "garg", averaging = "per_image";
  std::vector<std::string> masks;
  double min_depth = 1e-3, max_depth = 80, scale = 1;
  bool disparity = false, no_clamp = false;
  int batch = 4;
  app.add_option("--pred", pred_dir, "folder of predicted depth NAME.npy, (H, W) or (1, H, W), any float or int dtype; "
                                     "resized bilinearly to the ground truth's size")->required();
  app.add_option("--gt", gt_dir, "folder of ground-truth depth NAME.npy (metres; 0 or beyond the caps = no ground truth); "
                                 "every file needs a prediction of the same name")->required();
  app.add_option("--mask", masks, "a subset: NAME=FOLDER of NAME.npy masks (non-zero = in the subset; a missing file = "
                                  "no pixel of it in that image), e.g. object=masks/obj; repeatable");
  app.add_flag("--disparity", disparity, "the predictions are disparities: depth = 1 / value");
  app.add_option("--scaling", scaling, "median (per image; default), given (--scale), none, or batch_first_median "
                                       "(the released code's validation, batches of --batch-size images)")
      ->check(CLI::IsMember({"median", "given", "none", "batch_first_median"}));
  app.add_option("--scale", scale, "the scale of --scaling given");
  app.add_option("--batch-size", batch, "images per batch of --scaling batch_first_median (in file-name order)");
  app.add_option("--crop", crop, "garg (default), eigen or none")->check(CLI::IsMember({"garg", "eigen", "none"}));
  app.add_option("--averaging", averaging, "per_image (default) or pooled")->check(CLI::IsMember({"per_image", "pooled"}));
  app.add_option("--min-depth", min_depth, "valid ground truth > this, and the clamp (default 1e-3)");
  app.add_option("--max-depth", max_depth, "valid ground truth < this, and the clamp (default 80)");
  app.add_flag("--no-clamp", no_clamp, "do not clamp the scaled predictions to [min, max]");
  app.add_option("--json", json, "write the result (and the options) as JSON here");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;
  }
  try {
    eval::DepthEvalOptions o;
    o.min_depth = min_depth;
    o.max_depth = max_depth;
    o.scaling = eval::parse_depth_scaling(scaling);
    o.scale = scale;
    o.crop = eval::parse_depth_crop(crop);
    o.averaging = eval::parse_depth_averaging(averaging);
    o.clamp = !no_clamp;
    if (batch < 1) bad("--batch-size must be >= 1, got " + std::to_string(batch));
    std::vector<std::string> subset_names, subset_dirs;
    for (const std::string& m : masks) {
      const std::size_t eq = m.find('=');
      if (eq == std::string::npos || eq == 0 || eq + 1 == m.size()) bad("--mask must be NAME=FOLDER, got '" + m + "'");
      subset_names.push_back(m.substr(0, eq));
      subset_dirs.push_back(m.substr(eq + 1));
      if (!fs::is_directory(subset_dirs.back())) bad("--mask " + subset_names.back() + ": '" + subset_dirs.back() + "' is not a folder");
    }
    eval::DepthEvaluator ev(o, subset_names);
    const std::vector<std::string> names = npy_names(gt_dir, "--gt");
    if (names.empty()) bad("--gt '" + gt_dir + "' holds no .npy file");
    npy_names(pred_dir, "--pred");
    std::vector<std::int64_t> mask_images(subset_names.size(), 0);
    // Images go in batches (one image each unless batch_first_median).
    const std::size_t B = o.scaling == eval::DepthScaling::batch_first_median ? static_cast<std::size_t>(batch) : 1;
    for (std::size_t i0 = 0; i0 < names.size(); i0 += B) {
      const std::size_t n = std::min(B, names.size() - i0);
      std::vector<double> P, G;
      std::vector<std::vector<double>> M(subset_names.size());
      std::vector<bool> has_mask(subset_names.size(), false);
      Index H = 0, W = 0;
      for (std::size_t j = 0; j < n; ++j) {
        const std::string& name = names[i0 + j];
        const Tensor<double, 2> g = read_map((fs::path(gt_dir) / name).string());
        const std::string pp = (fs::path(pred_dir) / name).string();
        if (!fs::is_regular_file(pp)) bad("--pred: no prediction '" + pp + "' for the ground truth '" + name + "'");
        if (j == 0) H = g.shape()[0], W = g.shape()[1];
        if (g.shape()[0] != H || g.shape()[1] != W)
          bad("--scaling batch_first_median needs one ground-truth size per batch: '" + name + "' differs");
        Tensor<double, 2> p = read_map(pp);
        if (disparity)
          for (Index k = 0; k < p.numel(); ++k) p.data()[k] = p.data()[k] > 0 ? 1.0 / p.data()[k] : 0.0;
        p = resize(p, H, W);
        P.insert(P.end(), p.data(), p.data() + p.numel());
        G.insert(G.end(), g.data(), g.data() + g.numel());
        for (std::size_t k = 0; k < subset_names.size(); ++k) {
          const std::string mp = (fs::path(subset_dirs[k]) / name).string();
          std::vector<double> mv(static_cast<std::size_t>(H * W), 0.0);
          if (fs::is_regular_file(mp)) {
            const Tensor<double, 2> m = read_map(mp);
            if (m.shape()[0] != H || m.shape()[1] != W)
              bad("--mask " + subset_names[k] + ": '" + mp + "' is " + std::to_string(m.shape()[0]) + " x " +
                  std::to_string(m.shape()[1]) + ", the ground truth " + std::to_string(H) + " x " + std::to_string(W));
            std::copy(m.data(), m.data() + m.numel(), mv.begin());
            has_mask[k] = true;
            mask_images[k] += 1;
          }
          M[k].insert(M[k].end(), mv.begin(), mv.end());
        }
      }
      const Index Bn = static_cast<Index>(n);
      std::vector<TensorView<const double, 3>> mv;
      for (std::size_t k = 0; k < subset_names.size(); ++k)
        mv.push_back(has_mask[k] ? TensorView<const double, 3>(M[k].data(), {Bn, H, W}) : TensorView<const double, 3>());
      try {
        ev.add_batch<double>(TensorView<const double, 3>(P.data(), {Bn, H, W}), TensorView<const double, 3>(G.data(), {Bn, H, W}),
                             mv);
      } catch (const std::invalid_argument& e) {
        bad("'" + names[i0] + "'" + (n > 1 ? " (batch)" : "") + ": " + e.what());
      }
    }
    const eval::DepthEvalResult r = ev.result();
    if (r.all.images == 0) bad("no image has valid ground truth (" + std::to_string(min_depth) + " < gt < " + std::to_string(max_depth) + ")");
    for (std::size_t k = 0; k < subset_names.size(); ++k)
      if (r.subsets[k].second.images == 0)
        bad("--mask " + subset_names[k] + ": empty: no pixel with valid ground truth in any of the " +
            std::to_string(mask_images[k]) + " mask files found");
    std::printf("%lld images; scaling %s, crop %s, %s averaging, depth in (%g, %g) m%s%s\n",
                static_cast<long long>(r.images), eval::to_string(o.scaling), eval::to_string(o.crop),
                eval::to_string(o.averaging), o.min_depth, o.max_depth, o.clamp ? ", clamped" : "",
                disparity ? "; predictions read as disparity" : "");
    std::cout << eval::format_depth_table(r);
    if (!json.empty()) {
      std::ofstream f(json);
      if (!f) throw std::runtime_error("cannot write '" + json + "'");
      f << eval::depth_result_json(r) << "\n";
    }
    return 0;
  } catch (const std::invalid_argument& e) {
    std::fprintf(stderr, "insta_dm_eval_depth: error: %s\n", e.what());
    return 2;
  } catch (const std::exception& e) {  // unreadable or malformed files
    std::fprintf(stderr, "insta_dm_eval_depth: error: %s\n", e.what());
    return 2;
  }
}
