// insta_dm_eval_mots: MOTS measures (Voigtlaender et al. 2019; tracking/mots_metrics.hpp) of a
// prediction against ground truth, per class, with the paper's variant (IDS counted as 0, §4.2).
//
//   insta_dm_eval_mots --gt instances_txt --pred KITTI_VIS/mots [--json metrics.json]
//
// --gt and --pred are both KITTI MOTS .txt files, or both folders of sequences matched by name:
// .txt files (instances_txt/0002.txt) or folders of instance PNGs (instances/0002/000000.png); a
// sequence missing from --pred counts as empty.
// Exit status: 0 success, 2 bad command line or input files, 1 anything else.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <exception>
#include <fstream>
#include <map>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>
#include <insta_dm/io/mots.hpp>
#include <insta_dm/io/image.hpp>
#include <insta_dm/tracking/mots_metrics.hpp>

#include "common.hpp"

namespace {

using namespace insta_dm;
namespace fs = std::filesystem;

std::string num(double v) {
  if (std::isnan(v)) return "null";
  char b[32];
  std::snprintf(b, sizeof b, "%.4f", v);
  return b;
}

std::string json_counts(const tracking::MotsCounts& c) {
  return "{\"sMOTSA\": " + num(100 * c.smotsa()) + ", \"MOTSA\": " + num(100 * c.motsa()) + ", \"MOTSP\": " +
         num(100 * c.motsp()) + ", \"IDS\": " + std::to_string(c.ids) + ", \"TP\": " + std::to_string(c.tp) + ", \"FP\": " +
         std::to_string(c.fp) + ", \"FN\": " + std::to_string(c.fn) + ", \"soft_TP\": " + num(c.soft_tp) + ", \"GT\": " +
         std::to_string(c.gt) + ", \"ignored\": " + std::to_string(c.ignored) + ", \"sMOTSA_ids0\": " + num(100 * c.smotsa(false)) +
         ", \"MOTSA_ids0\": " + num(100 * c.motsa(false)) + "}";
}

}  // namespace

int main(int argc, char** argv) {
  std::string gt, pred, json;
  std::vector<int> classes;
  tracking::MotsOptions opt;
  CLI::App app{"insta_dm_eval_mots: sMOTSA, MOTSA, MOTSP, IDS, TP, FP, FN (Voigtlaender et al. 2019) per class, and "
               "the paper's variant with IDS counted as 0"};
  app.add_option("--gt", gt, "ground truth: a KITTI MOTS .txt file or a folder of them")->required();
  app.add_option("--pred", pred, "prediction: the same kind as --gt")->required();
  app.add_option("--json", json, "write the table as JSON too");
  app.add_option("--classes", classes, "classes to evaluate (default: all but the ignore class)")->delimiter(',');
  app.add_option("--ignore-class", opt.ignore_class, "ground-truth class of ignore regions (-1: none)")->capture_default_str();
  CLI11_PARSE(app, argc, argv);
  try {
    std::vector<std::pair<std::string, std::string>> seqs;  // (gt file, pred file or "")
    if (fs::is_regular_file(gt)) {  // one sequence: --pred a .txt file or a folder of PNGs
      if (!fs::exists(pred)) throw std::invalid_argument("--pred '" + pred + "' does not exist");
      seqs.push_back({gt, pred});
    } else {
      if (!fs::is_directory(pred)) throw std::invalid_argument("--gt is a folder, so --pred must be one: '" + pred + "'");
      std::vector<std::string> names = annotate::sorted_files(gt, {".txt"});
      if (names.empty())
        for (const auto& e : fs::directory_iterator(gt))
          if (e.is_directory()) names.push_back(e.path().string());
      std::sort(names.begin(), names.end());
      for (const std::string& g : names) {
        // The same sequence name in --pred, as a .txt file or a folder of PNGs.
        const std::string stem = fs::path(g).stem().string();
        std::string found;
        for (const fs::path& p : {fs::path(pred) / (stem + ".txt"), fs::path(pred) / stem})
          if (found.empty() && fs::exists(p)) found = p.string();
        seqs.push_back({g, found});
      }
      if (seqs.empty()) throw std::invalid_argument("--gt '" + gt + "' holds no .txt files or sequence folders");
    }
    tracking::MotsAccumulator acc(opt);
    for (const auto& [g, p] : seqs) {
      const annotate::MaskSource gs(g, true, 0);
      if (!p.empty()) {
        const annotate::MaskSource ps(p, true, 0, gs.num_frames(), gs.height(), gs.width());
        if (ps.height() != gs.height() || ps.width() != gs.width())
          throw std::invalid_argument("'" + p + "' has masks of " + std::to_string(ps.width()) + " x " + std::to_string(ps.height()) +
                                      ", its ground truth '" + g + "' " + std::to_string(gs.width()) + " x " +
                                      std::to_string(gs.height()));
        if (ps.num_frames() > gs.num_frames())
          throw std::invalid_argument("'" + p + "' has frames up to " + std::to_string(ps.num_frames() - 1) +
                                      ", its ground truth '" + g + "' only up to " + std::to_string(gs.num_frames() - 1));
        for (Index t = 0; t < gs.num_frames(); ++t) {
          const tracking::InstanceFrame h = ps.frame(t);
          acc.add_frame(gs.frame(t), &h);
        }
      } else {
        for (Index t = 0; t < gs.num_frames(); ++t) acc.add_frame(gs.frame(t));
      }
      acc.end_sequence();
    }
    std::map<int, tracking::MotsCounts> total = acc.counts();
    if (!classes.empty()) {
      std::map<int, tracking::MotsCounts> sel;
      for (int c : classes) sel[c] = total[c];
      total = sel;
    }
    tracking::MotsCounts all;
    for (const auto& [cls, c] : total) all += c;
    std::printf("%zu sequence(s)\n%-8s %8s %8s %8s %6s %7s %6s %6s | %12s %11s\n", seqs.size(), "class", "sMOTSA", "MOTSA",
                "MOTSP", "IDS", "TP", "FP", "FN", "sMOTSA(IDS0)", "MOTSA(IDS0)");
    auto row = [](const std::string& name, const tracking::MotsCounts& c) {
      std::printf("%-8s %8.1f %8.1f %8.1f %6lld %7lld %6lld %6lld | %12.1f %11.1f\n", name.c_str(), 100 * c.smotsa(),
                  100 * c.motsa(), 100 * c.motsp(), static_cast<long long>(c.ids), static_cast<long long>(c.tp),
                  static_cast<long long>(c.fp), static_cast<long long>(c.fn), 100 * c.smotsa(false), 100 * c.motsa(false));
    };
    const std::map<int, std::string> names{{1, "car"}, {2, "ped"}};
    for (const auto& [cls, c] : total) row(names.count(cls) ? names.at(cls) : "class " + std::to_string(cls), c);
    if (total.size() > 1) row("all", all);
    if (!json.empty()) {
      std::string s = "{\"sequences\": " + std::to_string(seqs.size()) + ", \"classes\": {";
      bool first = true;
      for (const auto& [cls, c] : total) {
        s += (first ? "" : ", ") + std::string("\"") + std::to_string(cls) + "\": " + json_counts(c);
        first = false;
      }
      s += "}, \"all\": " + json_counts(all) + "}\n";
      std::ofstream(json) << s;
      if (!fs::is_regular_file(json)) throw std::runtime_error("cannot write '" + json + "'");
    }
    return 0;
  } catch (const std::invalid_argument& e) {
    std::fprintf(stderr, "insta_dm_eval_mots: error: %s\n", e.what());
    return 2;
  } catch (const io::FormatError& e) {
    std::fprintf(stderr, "insta_dm_eval_mots: error: %s\n", e.what());
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "insta_dm_eval_mots: error: %s\n", e.what());
    return 1;
  }
}
