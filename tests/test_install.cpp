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
  for (const char* script : {"torch_magicvo.py", "convert_flownet.py", "export_torch.py", "import_torch.py"})
    EXPECT_TRUE(fs::exists(prefix / "share/magicvo/scripts" / script)) << script;

  // The installed command's defaults are the installed files, never the source tree's: each
  // option's default, as its help prints it.
  const fs::path shipped = prefix / "share/magicvo";
  for (const auto& [command, file] : std::vector<std::pair<std::string, fs::path>>{
           {"tune", shipped / "configs/demo.yaml"},
           {"bench ranks", shipped / "configs/demo.yaml"},
           {"bench step", shipped / "configs/paper.yaml"},
           {"bench step", shipped / "scripts/torch_magicvo.py"}}) {
    ASSERT_EQ(shell(fmt::format("'{}' {} --help", (prefix / "bin/magicvo").string(), command), output), 0) << output;
    EXPECT_NE(output.find(file.string()), std::string::npos) << command << ": " << output;
    for (const char* folder : {"/configs/", "/scripts/"})
      EXPECT_EQ(output.find(MAGICVO_SOURCE_DIR + std::string(folder)), std::string::npos) << command << ": " << output;
  }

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

  // The rest of the API, through a program of its own built the same way: the devices, an untrained
  // model of a configuration, the metrics and the poses files.
  const fs::path api_program = work / "api_calls.cpp";
  std::ofstream(api_program) << R"(#include <magicvo/magicvo.hpp>
#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <vector>
int main(int, char** argv) {
  const auto devices = magicvo::api::list_devices();
  std::printf("devices %zu first %s\n", devices.size(), devices.at(0).id.c_str());
  auto model = magicvo::api::Predictor::from_config(argv[1]);
  std::printf("untrained %dx%d window %zu\n", model.input_width(), model.input_height(), model.default_window());
  std::vector<std::string> frames;
  for (const auto& e : std::filesystem::directory_iterator(argv[2])) frames.push_back(e.path());
  std::sort(frames.begin(), frames.end());
  std::printf("pairs %zu\n", model.predict(frames).size());
  const auto truth = magicvo::api::read_poses(argv[3]);
  magicvo::api::write_poses(argv[4], truth);
  const auto score = magicvo::api::score(truth, magicvo::api::read_poses(argv[4]));
  std::printf("self score t %.3f r %.3f ate %.3f\n", score.t_rel_percent, score.r_rel_deg_per_100m, score.ate_m);
  try {
    magicvo::api::Predictor::load(argv[5]);
  } catch (const magicvo::api::Error& error) {
    std::printf("error %s\n", error.what());
  }
}
)";
  const fs::path api_binary = work / "api_calls";
  ASSERT_EQ(shell(fmt::format("'{}' {} '{}' {} {} -o '{}'", MAGICVO_CXX_COMPILER, MAGICVO_CXX_FLAGS, api_program.string(),
                              flags, MAGICVO_EXE_LINKER_FLAGS, api_binary.string()),
                  output), 0)
      << output;
  ASSERT_EQ(shell(fmt::format("'{}' '{}' '{}' '{}' '{}' '{}'", api_binary.string(), kTinyConfig,
                              (fs::path(dataset()) / "sequences/01/image_2").string(),
                              (fs::path(dataset()) / "poses/01.txt").string(), (work / "copy.txt").string(),
                              (work / "missing.h5").string()),
                  output), 0)
      << output;
  EXPECT_TRUE(std::regex_search(output, std::regex("devices [1-9]\\d* first \\d+:\\d+"))) << output;
  EXPECT_NE(output.find("untrained 128x64 window 3"), std::string::npos) << output;
  EXPECT_NE(output.find("pairs 39"), std::string::npos) << output;
  EXPECT_NE(output.find("self score t 0.000 r 0.000 ate 0.000"), std::string::npos) << output;
  EXPECT_NE(output.find("error "), std::string::npos) << output;
  EXPECT_NE(output.find("missing.h5"), std::string::npos) << output;
  EXPECT_EQ(read_file(work / "copy.txt"), read_file(fs::path(dataset()) / "poses/01.txt"));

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
    // The version the program reports is the build's (CMakeLists.txt's project version).
    EXPECT_NE(output.find("MagicVO-CL " MAGICVO_PROJECT_VERSION " on "), std::string::npos) << output;
    EXPECT_NE(output.find(": 40 poses written"), std::string::npos) << output;
    const std::string expected = read_file(work / "magicvo_predict.txt");
    EXPECT_EQ(std::count(expected.begin(), expected.end(), '\n'), 40);
    EXPECT_EQ(read_file(out), expected) << program;
  }
}

}  // namespace
}  // namespace magicvo
