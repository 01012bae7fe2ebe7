#pragma once
// A small typed layer over HDF5 (the C++ API of libhdf5): datasets of float, double or integers by
// slash path with their shapes, strings, and listing of groups. Every failure is an Error that
// names the file and the dataset. Used by checkpoints, pretrained weights and the PyTorch parity data.
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "runtime/tensor.hpp"

namespace H5 {
class H5File;
}

namespace magicvo {

class Hdf5File {
 public:
  // kRead opens a file on disk. kCreate builds the file in memory (HDF5's core driver), and it
  // reaches the disk only at close(), whole, through the checked output path (io/output_file.hpp):
  // HDF5 itself never writes to the disk, so a failing write cannot leave HDF5 with a handle it
  // can neither close nor abandon. `expected_bytes` sizes the memory it grows by.
  enum class Mode { kRead, kCreate };
  Hdf5File(const std::string& path, Mode mode, size_t expected_bytes = 0);
  ~Hdf5File();
  Hdf5File(Hdf5File&&) noexcept;
  Hdf5File& operator=(Hdf5File&&) noexcept;

  const std::string& path() const { return path_; }
  bool exists(const std::string& object) const;  // a dataset or group at that path
  Shape shape_of(const std::string& dataset) const;
  // Whether a dataset stores floating-point values (not integers or text).
  bool holds_floats(const std::string& dataset) const;
  // Names directly under `group` ("/" for the root), sorted.
  std::vector<std::string> list(const std::string& group) const;

  // Values of a numeric dataset converted to T (HDF5 converts between float and double).
  template <typename T>
  std::vector<T> read(const std::string& dataset, Shape* shape = nullptr) const;
  // Reads a dataset whose shape must be `expected`; says what was found otherwise.
  template <typename T>
  std::vector<T> read_exactly(const std::string& dataset, const Shape& expected) const;
  std::string read_string(const std::string& dataset) const;

  // Writes a dataset (creating the groups on its path); T is stored as itself.
  template <typename T>
  void write(const std::string& dataset, const Shape& shape, const std::vector<T>& values);
  void write_string(const std::string& dataset, const std::string& value);
  // Closes the file; a created one is first written to its path (an Error names the path and the
  // reason when that fails, and the path keeps what it held).
  void close();
  // A created file's bytes, the file then closed without writing it (a checkpoint writes them
  // itself, keeping its previous one).
  std::vector<unsigned char> take_image();

 private:
  void ensure_groups(const std::string& dataset);
  std::string path_;
  Mode mode_;
  std::unique_ptr<H5::H5File> file_;
};

// Device tensor <-> dataset helpers.
template <typename T>
void write_tensor(Hdf5File& file, const std::string& dataset, const Tensor<T>& tensor);
// Fills `tensor` from a floating-point dataset of exactly its shape, whose every value must be
// finite (and not negative, for sums of squares).
enum class Values { kFinite, kNonNegative };
template <typename T>
void read_tensor(const Hdf5File& file, const std::string& dataset, Tensor<T>& tensor, Values allowed = Values::kFinite);

}  // namespace magicvo
