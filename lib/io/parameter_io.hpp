#pragma once
// Parameters by name to and from an HDF5 group (`<group>/<name>` datasets of the parameter's shape),
// as checkpoints, pretrained weights and the PyTorch parity data store them.
#include <string>

#include "io/hdf5.hpp"
#include "layers/parameter.hpp"

namespace magicvo {

template <typename T>
void save_parameters(Hdf5File& file, const std::string& group, const ParameterList<T>& parameters);

// Loads every parameter from `<group>/<name>`. Before touching any parameter it checks them all
// and reports, in one error, every name that is missing, every shape that differs, and (when
// `strict`) every dataset in the group that no parameter claims.
template <typename T>
void load_parameters(const Hdf5File& file, const std::string& group, const ParameterList<T>& parameters,
                     bool strict = true);

}  // namespace magicvo
