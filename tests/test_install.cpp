// The installed library as another project uses it: `cmake --install` to a fresh prefix, the
// example (examples/predict) copied out of the source tree and built against that prefix alone,
// with CMake's find_package and with pkg-config, predicting a rendered sequence with a checkpoint
// trained here: its trajectory must be `magicvo predict`'s, digit for digit.
#include <gtest/gtest.h>

#include <regex>

#include "core/process.hpp"
#include "test_support.hpp"
#include "trainer_support.hpp"
#include "trainers/trainer.hpp"

namespace magicvo {
namespace {

int shell(const std::string& command, std::string& output) {
  const int status = run_command(command + " 2>&1", output);
  return status;
}

// Every file under `folder`, relative to it.
std::vector<std::string> files_under(const fs::path& folder) {
  std::vector<std::string> out;
  for (const auto& entry : fs::recursive_directory_iterator(folder))
    if (!entry.is_directory()) out.push_back(fs::relative(entry.path(), folder).string());
  std::sort(out.begin(), out.end());
  return out;
}

TEST(Install, AProgramBuiltAgainstTheInstallPredictsAsMagicvoPredictDoes) {
  const fs::path work = scratch("install");
  const fs::path prefix = work / "prefix";
  std::string output;
  ASSERT_EQ(shell(fmt::format("'{}' --install '{}' --prefix '{}'", MAGICVO_CMAKE, MAGICVO_BUILD_DIR, prefix.string()),
                  output), 0)
      << output;

  // What is installed: the command, the library, one header, the CMake package, pkg-config, the configs.
  EXPECT_TRUE(fs::exists(prefix / "bin/magicvo"));
  EXPECT_TRUE(fs::exists(prefix / "lib/libmagicvo.so"));
  EXPECT_EQ(files_under(prefix / "include"), std::vector<std::string>{"magicvo/magicvo.hpp"});
  EXPECT_TRUE(fs::exists(prefix / "lib/cmake/MagicVO/MagicVOConfig.cmake"));
  EXPECT_TRUE(fs::exists(prefix / "lib/cmake/MagicVO/MagicVOConfigVersion.cmake"));
  EXPECT_TRUE(fs::exists(prefix / "lib/pkgconfig/magicvo.pc"));
  EXPECT_TRUE(fs::exists(prefix / "share/magicvo/configs/paper.yaml"));

  // Nothing of the library but its public API is exported.
  ASSERT_EQ(shell(fmt::format("nm -D -C --defined-only '{}'", (prefix / "lib/libmagicvo.so").string()), output), 0)
      << output;
  size_t api_symbols = 0;
  std::istringstream symbols(output);
  for (std::string line; std::getline(symbols, line);) {
    if (line.find("magicvo::") == std::string::npos) continue;
    EXPECT_NE(line.find("magicvo::api::"), std::string::npos) << "exported beyond the API: " << line;
    ++api_symbols;
  }
  EXPECT_GE(api_symbols, 10u) << output;

  // The example, out of the source tree, built against the prefix alone. The compiler flags are the
  // library's (an AddressSanitizer build needs the program built with it too).
  const fs::path source = work / "example", build = work / "example-build";
  fs::copy(fs::path(MAGICVO_SOURCE_DIR) / "examples/predict", source, fs::copy_options::recursive);
  ASSERT_EQ(shell(fmt::format("'{}' -S '{}' -B '{}' -DCMAKE_PREFIX_PATH='{}' -DCMAKE_CXX_COMPILER='{}' "
                              "-DCMAKE_CXX_FLAGS='{}' -DCMAKE_EXE_LINKER_FLAGS='{}' && '{}' --build '{}'",
                              MAGICVO_CMAKE, source.string(), build.string(), prefix.string(), MAGICVO_CXX_COMPILER,
                              MAGICVO_CXX_FLAGS, MAGICVO_EXE_LINKER_FLAGS, MAGICVO_CMAKE, build.string()),
                  output), 0)
      << output;
  // No path into the source tree or the library's build in what the example's build used.
  for (const std::string& file : files_under(build)) {
    if (file.rfind("predict_frames", 0) == 0 && file.find('/') == std::string::npos) continue;  // the program
    const std::string text = read_file(build / file);
    EXPECT_EQ(text.find(MAGICVO_SOURCE_DIR "/"), std::string::npos) << file << " refers to the source tree";
    EXPECT_EQ(text.find(std::string(MAGICVO_BUILD_DIR) + "/"), std::string::npos) << file << " refers to the build";
  }
  // And with pkg-config instead of CMake.
  ASSERT_EQ(shell(fmt::format("PKG_CONFIG_PATH='{}' pkg-config --cflags --libs magicvo", (prefix / "lib/pkgconfig").string()),
                  output), 0)
      << output;
  std::string flags = output;
  flags.erase(flags.find_last_not_of(" \n") + 1);
  const fs::path with_pkg_config = work / "predict_frames_pkg_config";
  ASSERT_EQ(shell(fmt::format("'{}' {} '{}' {} {} -o '{}'", MAGICVO_CXX_COMPILER, MAGICVO_CXX_FLAGS,
                              (source / "predict_frames.cpp").string(), flags, MAGICVO_EXE_LINKER_FLAGS,
                              with_pkg_config.string()),
                  output), 0)
      << output;

  // A checkpoint of a few steps of the tiny configuration, and sequence 01 predicted three ways.
  TrainOptions train;
  train.config = kTinyConfig;
  train.data = dataset();
  train.out = (work / "run").string();
  train.max_steps = 3;
  train.quiet = true;
  const std::string checkpoint = run_training(train).last_checkpoint;
  const fs::path sequence = fs::path(dataset()) / "sequences/01";
  ASSERT_EQ(shell(fmt::format("'{}' predict --checkpoint '{}' --sequence '{}' --out '{}'", MAGICVO_CLI_PATH, checkpoint,
                              sequence.string(), (work / "magicvo_predict.txt").string()),
                  output), 0)
      << output;
  for (const fs::path& program : {build / "predict_frames", with_pkg_config}) {
    const fs::path out = work / (program.filename().string() + ".txt");
    ASSERT_EQ(shell(fmt::format("'{}' '{}' '{}' '{}'", program.string(), checkpoint, (sequence / "image_2").string(),
                                out.string()),
                    output), 0)
        << output;
    EXPECT_TRUE(std::regex_search(output, std::regex("MagicVO-CL 0\\.1\\.\\d+ on .*: 40 poses written"))) << output;
    const std::string expected = read_file(work / "magicvo_predict.txt");
    EXPECT_EQ(std::count(expected.begin(), expected.end(), '\n'), 40);
    EXPECT_EQ(read_file(out), expected) << program;
  }
}

}  // namespace
}  // namespace magicvo
