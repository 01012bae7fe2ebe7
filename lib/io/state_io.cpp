#include "io/state_io.hpp"

#include <set>

#include "core/error.hpp"

namespace magicvo {

template <typename T>
void save_state(Hdf5File& file, const std::string& group, const std::vector<StateTensor<T>>& state) {
  for (const auto& s : state) write_tensor(file, group + "/" + s.name, *s.value);
}

template <typename T>
void load_state(const Hdf5File& file, const std::string& group, const std::vector<StateTensor<T>>& state,
                bool strict, const std::vector<std::string>& others) {
  std::string problems;
  std::set<std::string> claimed(others.begin(), others.end());
  for (const auto& s : state) {
    const std::string dataset = group + "/" + s.name;
    claimed.insert(s.name);
    if (!file.exists(dataset)) {
      problems += fmt::format("\n  missing: {} (shape {})", dataset, shape_string(s.value->shape()));
      continue;
    }
    const Shape found = file.shape_of(dataset);
    if (found != s.value->shape())
      problems += fmt::format("\n  wrong shape: {} is {} in the file, the model's is {}", dataset, shape_string(found),
                              shape_string(s.value->shape()));
  }
  if (strict && file.exists(group)) {
    // Names may contain dots but not slashes, so the group's direct children are the candidates.
    for (const auto& name : file.list(group))
      if (!claimed.count(name)) problems += fmt::format("\n  not in the model: {}/{}", group, name);
  }
  if (!problems.empty()) fail("HDF5 file {}: parameters in '{}' do not match the model:{}", file.path(), group, problems);
  for (const auto& s : state) read_tensor(file, group + "/" + s.name, *s.value);
}

template void save_state<float>(Hdf5File&, const std::string&, const std::vector<StateTensor<float>>&);
template void save_state<double>(Hdf5File&, const std::string&, const std::vector<StateTensor<double>>&);
template void load_state<float>(const Hdf5File&, const std::string&, const std::vector<StateTensor<float>>&, bool,
                                const std::vector<std::string>&);
template void load_state<double>(const Hdf5File&, const std::string&, const std::vector<StateTensor<double>>&, bool,
                                 const std::vector<std::string>&);

}  // namespace magicvo
