// insta_dm/io/mots_png.hpp: instance-id maps as 16-bit PNG, the KITTI MOTS / MOTSChallenge
// "instances" format (Voigtlaender et al. 2019): one grey PNG per frame, pixel value
// class_id * 1000 + instance (0 background; 10000 an ignore region), read and written through
// io/image.hpp (read_png16 / write_png16; link libpng: insta_dm_use_image_io). Apart from
// io/mots.hpp so that the RLE and text readers need no image library.
#pragma once

#include <algorithm>
#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "../tensor.hpp"
#include "image.hpp"
#include "npy.hpp"

namespace insta_dm::io {

/// The masks of an instance-id map.
struct IdMapMasks {
  Tensor<float, 3> masks;      ///< (N, H, W) 0/1, one per distinct non-zero value, by increasing value
  std::vector<int> ids;        ///< the value (class_id * 1000 + instance)
  std::vector<int> class_ids;  ///< value / 1000
};

/// Splits an id map (H, W) into masks (0 is background).
inline IdMapMasks masks_from_id_map(const Tensor<std::uint16_t, 2>& map) {
  const Index H = map.shape()[0], W = map.shape()[1];
  std::map<int, Index> index;
  for (Index i = 0; i < H * W; ++i)
    if (map.data()[i] != 0) index.emplace(map.data()[i], 0);
  IdMapMasks out;
  Index k = 0;
  for (auto& [v, idx] : index) {
    idx = k++;
    out.ids.push_back(v);
    out.class_ids.push_back(v / 1000);
  }
  out.masks = Tensor<float, 3>({k, H, W});
  for (Index i = 0; i < H * W; ++i)
    if (map.data()[i] != 0) out.masks.data()[index.at(map.data()[i]) * H * W + i] = 1.0f;
  return out;
}

/// The id map (H, W) of masks (N, H, W) with values ids[k] (each in 1 .. 65535). Where masks
/// overlap the first of them wins (KITTI MOTS masks never overlap).
inline Tensor<std::uint16_t, 2> id_map_from_masks(const Tensor<float, 3>& masks, const std::vector<int>& ids) {
  const Index N = masks.shape()[0], H = masks.shape()[1], W = masks.shape()[2];
  if (static_cast<Index>(ids.size()) != N)
    throw std::invalid_argument("id_map_from_masks: argument 'ids' must hold one value per mask (" + std::to_string(N) + "), got " +
                                std::to_string(ids.size()));
  for (int v : ids)
    if (v < 1 || v > 65535) throw std::invalid_argument("id_map_from_masks: ids must be in [1, 65535], got " + std::to_string(v));
  Tensor<std::uint16_t, 2> map({H, W});
  for (Index k = N - 1; k >= 0; --k)
    for (Index i = 0; i < H * W; ++i)
      if (masks.data()[k * H * W + i] > 0.5f) map.data()[i] = static_cast<std::uint16_t>(ids[static_cast<std::size_t>(k)]);
  return map;
}

/// Reads a KITTI MOTS instance PNG (FormatError naming the file if it is not single-channel).
inline IdMapMasks read_instance_png(const std::string& path) { return masks_from_id_map(read_png16(path)); }

/// Writes masks with their ids as a 16-bit instance PNG.
inline void write_instance_png(const std::string& path, const Tensor<float, 3>& masks, const std::vector<int>& ids) {
  write_png16(path, id_map_from_masks(masks, ids));
}

}  // namespace insta_dm::io
