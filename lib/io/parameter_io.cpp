#include "io/parameter_io.hpp"

#include <set>

#include "core/error.hpp"

namespace magicvo {

template <typename T>
void save_parameters(Hdf5File& file, const std::string& group, const ParameterList<T>& parameters) {
  for (const auto* p : parameters) write_tensor(file, group + "/" + p->name, p->value);
}

template <typename T>
void load_parameters(const Hdf5File& file, const std::string& group, const ParameterList<T>& parameters,
                     bool strict) {
  std::string problems;
  std::set<std::string> claimed;
  for (const auto* p : parameters) {
    const std::string dataset = group + "/" + p->name;
    claimed.insert(p->name);
    if (!file.exists(dataset)) {
      problems += fmt::format("\n  missing: {} (shape {})", dataset, shape_string(p->value.shape()));
      continue;
    }
    const Shape found = file.shape_of(dataset);
    if (found != p->value.shape())
      problems += fmt::format("\n  wrong shape: {} is {} in the file, the model's is {}", dataset, shape_string(found),
                              shape_string(p->value.shape()));
  }
  if (strict && file.exists(group)) {
    // Names may contain dots but not slashes, so the group's direct children are the candidates.
    for (const auto& name : file.list(group))
      if (!claimed.count(name)) problems += fmt::format("\n  not in the model: {}/{}", group, name);
  }
  if (!problems.empty()) fail("HDF5 file {}: parameters in '{}' do not match the model:{}", file.path(), group, problems);
  for (auto* p : parameters) read_tensor(file, group + "/" + p->name, p->value);
}

template void save_parameters<float>(Hdf5File&, const std::string&, const ParameterList<float>&);
template void save_parameters<double>(Hdf5File&, const std::string&, const ParameterList<double>&);
template void load_parameters<float>(const Hdf5File&, const std::string&, const ParameterList<float>&, bool);
template void load_parameters<double>(const Hdf5File&, const std::string&, const ParameterList<double>&, bool);

}  // namespace magicvo
