#pragma once
// A module's named state (layers/module.hpp: parameters and buffers) to and from an HDF5 group,
// `<group>/<name>` datasets of each tensor's shape, as checkpoints, pretrained weights and the
// PyTorch parity data store them.
#include <string>
#include <vector>

#include "io/hdf5.hpp"
#include "layers/module.hpp"

namespace magicvo {

template <typename T>
void save_state(Hdf5File& file, const std::string& group, const std::vector<StateTensor<T>>& state);

// Loads every tensor from `<group>/<name>`. Before touching any it checks them all and reports, in
// one error, every name that is missing, every shape that differs, and (when `strict`) every
// dataset in the group that no tensor claims and that is not among `others` (the datasets a caller
// reads from the group itself).
template <typename T>
void load_state(const Hdf5File& file, const std::string& group, const std::vector<StateTensor<T>>& state,
                bool strict = true, const std::vector<std::string>& others = {});

}  // namespace magicvo
