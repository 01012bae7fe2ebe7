#include "io/hdf5.hpp"

#include <H5Cpp.h>

#include <algorithm>
#include <cmath>

#include "core/error.hpp"
#include "io/input_file.hpp"
#include "io/output_file.hpp"

namespace magicvo {

namespace {

template <typename T>
const H5::PredType& memory_type();
template <>
const H5::PredType& memory_type<float>() { return H5::PredType::NATIVE_FLOAT; }
template <>
const H5::PredType& memory_type<double>() { return H5::PredType::NATIVE_DOUBLE; }
template <>
const H5::PredType& memory_type<int64_t>() { return H5::PredType::NATIVE_INT64; }
template <>
const H5::PredType& memory_type<uint64_t>() { return H5::PredType::NATIVE_UINT64; }
template <>
const H5::PredType& memory_type<int32_t>() { return H5::PredType::NATIVE_INT32; }
template <>
const H5::PredType& memory_type<uint8_t>() { return H5::PredType::NATIVE_UINT8; }

struct QuietErrors {
  QuietErrors() {
    H5::Exception::dontPrint();
  }
};
const QuietErrors quiet_errors;  // HDF5 would print its error stack on stderr; we raise Errors instead

[[noreturn]] void rethrow(const std::string& file, const std::string& what, const H5::Exception& error) {
  fail("HDF5 file {}: {}: {}", file, what, error.getDetailMsg());
}

}  // namespace

Hdf5File::Hdf5File(const std::string& path, Mode mode, size_t expected_bytes) : path_(path), mode_(mode) {
  if (mode == Mode::kRead) check_regular_input(path, "HDF5 file");
  try {
    if (mode == Mode::kRead) {
      file_ = std::make_unique<H5::H5File>(path, H5F_ACC_RDONLY);
    } else {
      H5::FileAccPropList access;
      access.setCore(std::max<size_t>(expected_bytes, size_t(1) << 20), false);  // memory only
      file_ = std::make_unique<H5::H5File>(path, H5F_ACC_TRUNC, H5::FileCreatPropList::DEFAULT, access);
    }
  } catch (const H5::Exception& error) {
    rethrow(path, mode == Mode::kCreate ? "cannot create" : "cannot open (not HDF5, or damaged)", error);
  }
}

Hdf5File::~Hdf5File() = default;
Hdf5File::Hdf5File(Hdf5File&&) noexcept = default;
Hdf5File& Hdf5File::operator=(Hdf5File&&) noexcept = default;

bool Hdf5File::exists(const std::string& object) const {
  // Walk the path so that a missing intermediate group is "absent", not an error.
  size_t position = 0;
  while (true) {
    position = object.find('/', position + 1);
    const std::string prefix = object.substr(0, position);
    if (!prefix.empty() && prefix != "/" && !file_->nameExists(prefix)) return false;
    if (position == std::string::npos) return true;
  }
}

Shape Hdf5File::shape_of(const std::string& dataset) const {
  if (!exists(dataset)) fail("HDF5 file {}: no dataset '{}'", path_, dataset);
  try {
    const H5::DataSpace space = file_->openDataSet(dataset).getSpace();
    std::vector<hsize_t> dims(space.getSimpleExtentNdims());
    space.getSimpleExtentDims(dims.data());
    return Shape(dims.begin(), dims.end());
  } catch (const H5::Exception& error) {
    rethrow(path_, "reading the shape of '" + dataset + "'", error);
  }
}

bool Hdf5File::holds_floats(const std::string& dataset) const {
  if (!exists(dataset)) fail("HDF5 file {}: no dataset '{}'", path_, dataset);
  try {
    return file_->openDataSet(dataset).getTypeClass() == H5T_FLOAT;
  } catch (const H5::Exception& error) {
    rethrow(path_, "reading the type of '" + dataset + "'", error);
  }
}

std::vector<std::string> Hdf5File::list(const std::string& group) const {
  if (group != "/" && !exists(group)) fail("HDF5 file {}: no group '{}'", path_, group);
  try {
    H5::Group g = file_->openGroup(group);
    std::vector<std::string> names;
    for (hsize_t i = 0; i < g.getNumObjs(); ++i) names.push_back(g.getObjnameByIdx(i));
    std::sort(names.begin(), names.end());
    return names;
  } catch (const H5::Exception& error) {
    rethrow(path_, "listing group '" + group + "'", error);
  }
}

template <typename T>
std::vector<T> Hdf5File::read(const std::string& dataset, Shape* shape) const {
  const Shape dims = shape_of(dataset);
  if (shape) *shape = dims;
  std::vector<T> values(element_count(dims));
  try {
    H5::DataSet set = file_->openDataSet(dataset);
    const H5T_class_t type_class = set.getTypeClass();
    if (type_class != H5T_FLOAT && type_class != H5T_INTEGER)
      fail("HDF5 file {}: dataset '{}' is not numeric", path_, dataset);
    if (!values.empty()) set.read(values.data(), memory_type<T>());
  } catch (const H5::Exception& error) {
    rethrow(path_, "reading '" + dataset + "'", error);
  }
  return values;
}

template <typename T>
std::vector<T> Hdf5File::read_exactly(const std::string& dataset, const Shape& expected) const {
  Shape found;
  auto values = read<T>(dataset, &found);
  if (found != expected)
    fail("HDF5 file {}: dataset '{}' has shape {}, expected {}", path_, dataset, shape_string(found),
         shape_string(expected));
  return values;
}

std::string Hdf5File::read_string(const std::string& dataset) const {
  if (!exists(dataset)) fail("HDF5 file {}: no dataset '{}'", path_, dataset);
  try {
    H5::DataSet set = file_->openDataSet(dataset);
    std::string value;
    set.read(value, set.getStrType());
    return value;
  } catch (const H5::Exception& error) {
    rethrow(path_, "reading string '" + dataset + "'", error);
  }
}

void Hdf5File::ensure_groups(const std::string& dataset) {
  size_t position = 0;
  while ((position = dataset.find('/', position + 1)) != std::string::npos) {
    const std::string group = dataset.substr(0, position);
    if (!file_->nameExists(group)) file_->createGroup(group);
  }
}

template <typename T>
void Hdf5File::write(const std::string& dataset, const Shape& shape, const std::vector<T>& values) {
  if (element_count(shape) != values.size())
    fail("HDF5 file {}: writing '{}': {} values for shape {}", path_, dataset, values.size(), shape_string(shape));
  try {
    ensure_groups(dataset);
    std::vector<hsize_t> dims(shape.begin(), shape.end());
    H5::DataSpace space(static_cast<int>(dims.size()), dims.data());
    H5::DataSet set = file_->createDataSet(dataset, memory_type<T>(), space);
    if (!values.empty()) set.write(values.data(), memory_type<T>());
  } catch (const H5::Exception& error) {
    rethrow(path_, "writing '" + dataset + "'", error);
  }
}

void Hdf5File::write_string(const std::string& dataset, const std::string& value) {
  try {
    ensure_groups(dataset);
    H5::StrType type(H5::PredType::C_S1, H5T_VARIABLE);
    H5::DataSet set = file_->createDataSet(dataset, type, H5::DataSpace(H5S_SCALAR));
    set.write(value, type);
  } catch (const H5::Exception& error) {
    rethrow(path_, "writing string '" + dataset + "'", error);
  }
}

std::vector<unsigned char> Hdf5File::take_image() {
  if (!file_ || mode_ != Mode::kCreate) fail("HDF5 file {}: not a file being created", path_);
  std::vector<unsigned char> image;
  try {
    file_->flush(H5F_SCOPE_GLOBAL);  // the superblock's end-of-file address is written at a flush
    const ssize_t size = H5Fget_file_image(file_->getId(), nullptr, 0);
    if (size < 0) fail("HDF5 file {}: cannot take its image", path_);
    image.resize(size_t(size));
    if (H5Fget_file_image(file_->getId(), image.data(), image.size()) != size)
      fail("HDF5 file {}: cannot take its image", path_);
    file_->close();  // in memory only: nothing here touches the disk
  } catch (const H5::Exception& error) {
    rethrow(path_, "taking its image", error);
  }
  file_.reset();
  return image;
}

void Hdf5File::close() {
  if (!file_) return;
  if (mode_ == Mode::kCreate) {
    const std::vector<unsigned char> image = take_image();
    write_file(path_, std::string_view(reinterpret_cast<const char*>(image.data()), image.size()), "HDF5 file");
    return;
  }
  try {
    file_->close();
  } catch (const H5::Exception& error) {
    file_.reset();
    rethrow(path_, "closing", error);
  }
  file_.reset();
}

template <typename T>
void write_tensor(Hdf5File& file, const std::string& dataset, const Tensor<T>& tensor) {
  file.write(dataset, tensor.shape(), tensor.download());
}

template <typename T>
void read_tensor(const Hdf5File& file, const std::string& dataset, Tensor<T>& tensor, Values allowed) {
  // Weights and optimizer state are floating point: integers would be converted without a word.
  if (!file.holds_floats(dataset))
    fail("HDF5 file {}: dataset '{}' does not hold floating-point values (weights and optimizer state do)",
         file.path(), dataset);
  const std::vector<T> values = file.read_exactly<T>(dataset, tensor.shape());
  // Weights, optimizer state, pretrained encoders: a NaN or infinity loaded here would surface
  // steps later as a non-finite loss, or as `nan` poses, far from its cause.
  for (size_t i = 0; i < values.size(); ++i) {
    if (!std::isfinite(values[i]))
      fail("HDF5 file {}: dataset '{}' holds a non-finite value ({} at element {} of {})", file.path(), dataset,
           values[i], i, shape_string(tensor.shape()));
    if (allowed == Values::kNonNegative && values[i] < 0)
      fail("HDF5 file {}: dataset '{}' holds a negative value ({} at element {}): it is a sum of squares",
           file.path(), dataset, values[i], i);
  }
  tensor.upload(values);
}

#define MAGICVO_INSTANTIATE(T)                                                                     \
  template std::vector<T> Hdf5File::read<T>(const std::string&, Shape*) const;                    \
  template std::vector<T> Hdf5File::read_exactly<T>(const std::string&, const Shape&) const;      \
  template void Hdf5File::write<T>(const std::string&, const Shape&, const std::vector<T>&);
MAGICVO_INSTANTIATE(float)
MAGICVO_INSTANTIATE(double)
MAGICVO_INSTANTIATE(int64_t)
MAGICVO_INSTANTIATE(uint64_t)
MAGICVO_INSTANTIATE(int32_t)
MAGICVO_INSTANTIATE(uint8_t)
#undef MAGICVO_INSTANTIATE
template void write_tensor<float>(Hdf5File&, const std::string&, const Tensor<float>&);
template void write_tensor<double>(Hdf5File&, const std::string&, const Tensor<double>&);
template void read_tensor<float>(const Hdf5File&, const std::string&, Tensor<float>&, Values);
template void read_tensor<double>(const Hdf5File&, const std::string&, Tensor<double>&, Values);

}  // namespace magicvo
