// The kinds of the library's errors (lib/core/error.hpp): each failure is raised as its kind where
// it arises, with the message it always had, so callers (the Python package) can tell them apart.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

#include "core/error.hpp"
#include "datasets/kitti.hpp"
#include "datasets/layouts.hpp"
#include "runtime/context.hpp"
#include "test_support.hpp"
#include "trainers/checkpoint.hpp"
#include "trainers/config.hpp"

namespace magicvo {
namespace {

namespace fs = std::filesystem;

fs::path scratch(const std::string& name) {
  const fs::path folder = fs::path(::testing::TempDir()) / ("error_kinds_" + name);
  fs::remove_all(folder);
  fs::create_directories(folder);
  return folder;
}

TEST(ErrorKinds, AConfigurationErrorNamesItsKeyFileAndLine) {
  const std::string text = "model:\n  input_width: 64\n  lstm_hidden: many\n";
  try {
    parse_config(text, "my.yaml");
    FAIL() << "no error";
  } catch (const ConfigError& e) {
    EXPECT_EQ(e.key(), "model.lstm_hidden");
    EXPECT_EQ(e.file(), "my.yaml");
    EXPECT_EQ(e.line(), 3u);
    EXPECT_EQ(std::string(e.what()), "config my.yaml:3: model.lstm_hidden must be a whole number written in digits, got 'many'");
  }
  try {
    parse_config("model:\n  input_width: 64\ndata:\n  stepz: 3\n", "my.yaml");
    FAIL() << "no error";
  } catch (const ConfigError& e) {
    EXPECT_EQ(e.key(), "data.stepz");
    EXPECT_EQ(e.line(), 4u);
  }
  try {
    parse_config("# nothing\n", "empty.yaml");
    FAIL() << "no error";
  } catch (const ConfigError& e) {
    EXPECT_EQ(e.key(), "");  // the file as a whole
    EXPECT_EQ(e.file(), "empty.yaml");
  }
}

TEST(ErrorKinds, DataCheckpointAndDeviceErrorsAreTheirKinds) {
  const fs::path folder = scratch("kinds");
  std::ofstream(folder / "poses.txt") << "1 0 0 0 0 1 0 0 0 0 1 x\n";
  EXPECT_THROW(read_poses_file((folder / "poses.txt").string()), DataError);
  // A number that does not parse is the reader's (io/input_file) plain error, raised as data.
  try {
    read_poses_file((folder / "poses.txt").string());
  } catch (const DataError& e) {
    EXPECT_NE(std::string(e.what()).find("poses.txt:1"), std::string::npos) << e.what();
  }
  EXPECT_THROW(open_sequence(folder.string(), "07", true), DataError);
  std::ofstream(folder / "fake.h5") << "not HDF5";
  EXPECT_THROW(read_checkpoint_state((folder / "fake.h5").string()), CheckpointError);
  EXPECT_THROW(read_checkpoint_state((folder / "missing.h5").string()), CheckpointError);
  EXPECT_THROW(Context::open("no device has this name"), DeviceError);
  // Every kind is an Error: a caller that does not care catches one type.
  EXPECT_THROW(Context::open("no device has this name"), Error);
}

TEST(ErrorKinds, AsErrorKindRaisesPlainErrorsAsItsKindAndLetsKindsPass) {
  EXPECT_THROW(as_error_kind<DataError>([] { fail("plain"); }), DataError);
  EXPECT_THROW(as_error_kind<DataError>([] { fail_as<DeviceError>("a device's"); }), DeviceError);
  try {
    as_error_kind<CheckpointError>([] { fail("message {}", 7); });
  } catch (const CheckpointError& e) {
    EXPECT_STREQ(e.what(), "message 7");
  }
}

}  // namespace
}  // namespace magicvo
