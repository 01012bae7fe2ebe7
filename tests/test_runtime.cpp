// The OpenCL runtime: device selection, the program cache, build errors, tensors and views.
#include <fmt/ranges.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <atomic>
#include <filesystem>
#include <set>
#include <regex>
#include <fstream>
#include <thread>

#include "core/runtime_options.hpp"
#include "core/error.hpp"
#include "core/worker_pool.hpp"
#include "layers/activation.hpp"
#include "optim/grad_clip.hpp"
#include "runtime/elementwise.hpp"
#include "runtime/kernel_sources.hpp"
#include "runtime/tensor.hpp"
#include "test_support.hpp"

namespace magicvo {
namespace {

using testing::device;

DeviceEntry fake_device(size_t platform, size_t index, std::string name, bool gpu) {
  DeviceEntry entry;
  entry.platform_index = platform;
  entry.device_index = index;
  entry.platform_name = "Platform " + std::to_string(platform);
  entry.name = std::move(name);
  entry.is_gpu = gpu;
  entry.is_cpu = !gpu;
  return entry;
}

using testing::error_of;

TEST(DeviceSelection, DefaultIsFirstGpuElseFirstDevice) {
  std::vector<DeviceEntry> devices = {fake_device(0, 0, "pthread-cpu", false), fake_device(1, 0, "Radeon RX", true),
                                      fake_device(1, 1, "GeForce RTX", true)};
  EXPECT_EQ(choose_device(devices, "").name, "Radeon RX");
  devices.erase(devices.begin() + 1, devices.end());
  EXPECT_EQ(choose_device(devices, "").name, "pthread-cpu");
}

TEST(DeviceSelection, ByIndexAndByNameSubstring) {
  const std::vector<DeviceEntry> devices = {fake_device(0, 0, "pthread-cpu", false),
                                            fake_device(1, 0, "Radeon RX", true),
                                            fake_device(1, 1, "GeForce RTX", true)};
  EXPECT_EQ(choose_device(devices, "1:1").name, "GeForce RTX");
  EXPECT_EQ(choose_device(devices, "0:0").name, "pthread-cpu");
  EXPECT_EQ(choose_device(devices, "geforce").name, "GeForce RTX");  // case-insensitive
  EXPECT_EQ(choose_device(devices, "r").name, "pthread-cpu");        // all match: the first listed wins
  EXPECT_EQ(choose_device(devices, "R").name, "pthread-cpu");
}

TEST(DeviceSelection, NoMatchNamesTheSpecAndListsDevices) {
  const std::vector<DeviceEntry> devices = {fake_device(0, 0, "pthread-cpu", false)};
  const std::string by_index = error_of([&] { choose_device(devices, "2:5"); });
  EXPECT_NE(by_index.find("No OpenCL device 2:5"), std::string::npos) << by_index;
  EXPECT_NE(by_index.find("pthread-cpu"), std::string::npos) << by_index;
  const std::string by_name = error_of([&] { choose_device(devices, "titan"); });
  EXPECT_NE(by_name.find("'titan'"), std::string::npos) << by_name;
  EXPECT_NE(by_name.find("0:0"), std::string::npos) << by_name;
  const std::string none = error_of([&] { choose_device({}, ""); });
  EXPECT_NE(none.find("pocl-opencl-icd"), std::string::npos) << none;
}

TEST(DeviceSelection, EnvironmentVariableIsTheFallback) {
  RuntimeOptions options = runtime_options();
  options.device = "from-env";
  {
    const ScopedRuntimeOptions from_environment(options);
    EXPECT_EQ(device_spec_from(""), "from-env");
    EXPECT_EQ(device_spec_from("0:0"), "0:0");
  }
  options.device = "";
  const ScopedRuntimeOptions none(options);
  EXPECT_EQ(device_spec_from(""), "");
}

TEST(DeviceSelection, NoPlatformSaysWhichPackageBringsPocl) {
  // An empty vendor directory makes the ICD loader see no platform at all.
  std::string output;
  const int status = testing::run_command(
      std::string("OCL_ICD_VENDORS=/nonexistent-magicvo-vendors ") + MAGICVO_CLI_PATH + " devices", output);
  EXPECT_NE(status, 0) << output;
  EXPECT_NE(output.find("No OpenCL platform found"), std::string::npos) << output;
  EXPECT_NE(output.find("pocl-opencl-icd"), std::string::npos) << output;
}

TEST(DeviceSelection, UnknownDeviceFromEnvironmentFailsTheCommand) {
  std::string output;
  const int status = testing::run_command(
      std::string("MAGICVO_DEVICE=no-such-device-xyz ") + MAGICVO_CLI_PATH + " devices", output);
  EXPECT_NE(status, 0) << output;
  EXPECT_NE(output.find("'no-such-device-xyz'"), std::string::npos) << output;
}

TEST(DevicesCommand, ListsTheDeviceUnderTest) {
  std::string output;
  ASSERT_EQ(testing::run_command(std::string(MAGICVO_CLI_PATH) + " devices", output), 0) << output;
  const auto devices = enumerate_devices();
  for (const auto& entry : devices) EXPECT_NE(output.find(entry.name), std::string::npos) << output;
  EXPECT_NE(output.find("selected: "), std::string::npos) << output;
  EXPECT_NE(output.find("fp64"), std::string::npos) << output;
}

TEST(ProgramCache, BrokenKernelRaisesErrorWithBuildLog) {
  const std::string source = "kernel void broken(global float* x) { x[0] = undeclared_thing_42; }";
  try {
    device().build("broken_on_purpose.cl", source, "-DSOMETHING=1");
    FAIL() << "a kernel with an undeclared identifier built";
  } catch (const KernelBuildError& error) {
    EXPECT_EQ(error.kernel(), "broken_on_purpose.cl");
    EXPECT_EQ(error.options(), "-DSOMETHING=1");
    EXPECT_NE(error.build_log().find("undeclared_thing_42"), std::string::npos) << error.build_log();
    const std::string message = error.what();
    EXPECT_NE(message.find("broken_on_purpose.cl"), std::string::npos);
    EXPECT_NE(message.find("-DSOMETHING=1"), std::string::npos);
    EXPECT_NE(message.find("undeclared_thing_42"), std::string::npos);
  }
}

TEST(ProgramCache, BuildsOncePerNameAndOptions) {
  Context& context = device();
  const cl::Program& first = context.program("elementwise", "-DREAL=float");
  const cl::Program& again = context.program("elementwise", "-DREAL=float");
  EXPECT_EQ(first(), again());
  if (context.has_fp64()) {
    const cl::Program& other = context.program("elementwise", precision_options<double>());
    EXPECT_NE(first(), other());
  }
  EXPECT_EQ(&context.kernel("elementwise", "scale", "-DREAL=float"),
            &context.kernel("elementwise", "scale", "-DREAL=float"));
}

TEST(ProgramCache, UnknownFileOrFunctionIsNamed) {
  const std::string missing_file = error_of([] { device().program("no_such_kernel_file"); });
  EXPECT_NE(missing_file.find("kernels/no_such_kernel_file.cl"), std::string::npos) << missing_file;
  const std::string missing_function = error_of([] { device().kernel("elementwise", "no_such_function"); });
  EXPECT_NE(missing_function.find("no_such_function"), std::string::npos) << missing_function;
}

TEST(ProgramCache, EveryEmbeddedKernelFileBuildsInBothPrecisions) {
  Context& context = device();
  // Files whose kernels take their geometry as -D parameters get one valid set here.
  const std::map<std::string, std::string> geometry = {{"conv", " -DKSIZE=3 -DSTRIDE=2 -DPAD=1"}};
  for (const auto& [name, source] : embedded_kernel_sources()) {
    EXPECT_FALSE(source.empty()) << name;
    const std::string extra = geometry.count(name) ? geometry.at(name) : "";
    EXPECT_NO_THROW(context.program(name, precision_options<float>() + extra)) << name;
    if (context.has_fp64()) {
      EXPECT_NO_THROW(context.program(name, precision_options<double>() + extra)) << name;
    }
  }
}

// fill writes 16 elements per work-item with one vector store and the last n % 16 one by one: a
// view at an odd offset whose length spans two whole vectors and a tail gets every element and
// nothing beside it, in either precision.
template <typename T>
void expect_fill_of_view(size_t offset, size_t length) {
  Context& context = device();
  const auto values = testing::random_values<T>(100, 11);
  auto tensor = Tensor<T>::from_host(context, {100}, values);
  tensor.view(offset, {length}).fill(T(3));
  const auto after = tensor.download();
  for (size_t i = 0; i < after.size(); ++i)
    EXPECT_EQ(after[i], (i >= offset && i < offset + length) ? T(3) : values[i]) << "offset " << offset << " length " << length << " at " << i;
}

TEST(Tensor, FillCoversWholeVectorsAndTheTail) {
  for (const auto& [offset, length] : std::vector<std::pair<size_t, size_t>>{{5, 37}, {0, 32}, {17, 15}, {99, 1}}) {
    expect_fill_of_view<float>(offset, length);
    expect_fill_of_view<double>(offset, length);
  }
}

TEST(Tensor, UploadDownloadFillAndViews) {
  Context& context = device();
  const auto values = testing::random_values<float>(24, 7);
  auto tensor = Tensor<float>::from_host(context, {2, 3, 4}, values);
  EXPECT_EQ(tensor.download(), values);
  EXPECT_EQ(tensor.dim(2), 4u);

  auto middle = tensor.view(8, {4, 2});  // elements 8..15
  const auto middle_values = middle.download();
  EXPECT_EQ(middle_values, std::vector<float>(values.begin() + 8, values.begin() + 16));
  middle.fill(2.5f);
  const auto after = tensor.download();
  for (size_t i = 0; i < after.size(); ++i) EXPECT_EQ(after[i], (i >= 8 && i < 16) ? 2.5f : values[i]) << i;

  auto nested = middle.view(3, {2});  // elements 11..12 of the whole tensor
  EXPECT_EQ(nested.offset(), 11u);
  nested.upload({-1.0f, -2.0f});
  EXPECT_EQ(tensor.download()[11], -1.0f);
  EXPECT_EQ(tensor.download()[12], -2.0f);

  EXPECT_NE(error_of([&] { tensor.view(20, {5}); }).find("runs past the end"), std::string::npos);
  EXPECT_NE(error_of([&] { tensor.reshaped({5, 5}); }).find("cannot reshape"), std::string::npos);
  EXPECT_NE(error_of([&] { tensor.upload({1.0f}); }).find("upload of 1 values"), std::string::npos);
  EXPECT_EQ(Tensor<float>(context, {3, 3}).download(), std::vector<float>(9, 0.0f));  // zero-initialised
}

TEST(Tensor, DoublePrecisionWhereTheDeviceHasFp64) {
  Context& context = device();
  if (!context.has_fp64()) {
    const std::string message = error_of([&] { Tensor<double>(context, {2}); });
    EXPECT_NE(message.find("cl_khr_fp64"), std::string::npos) << message;
    MAGICVO_REQUIRE(false, context.info().name << " has no cl_khr_fp64 (the refusal above was checked)");
  }
  const std::vector<double> values = {1.0 / 3.0, -1e-300, 12345.678901234567};
  EXPECT_EQ(Tensor<double>::from_host(context, {3}, values).download(), values);
}

// A kernel on views at different offsets of two buffers reads and writes only the views' elements.
TEST(Elementwise, ScaleOnViewsMatchesTheHost) {
  Context& context = device();
  const auto x_values = testing::random_values<float>(1001, 1);
  const auto y_values = testing::random_values<float>(1010, 2);
  auto x = Tensor<float>::from_host(context, {1001}, x_values);
  auto y = Tensor<float>::from_host(context, {1010}, y_values);
  auto y_window = y.view(9, {1000});
  scale(2.0f, x.view(1, {1000}), y_window);
  auto result = y.download();
  for (size_t i = 0; i < 1010; ++i) {
    const float expected = (i >= 9 && i < 1009) ? 2.0f * x_values[i - 8] : y_values[i];
    EXPECT_FLOAT_EQ(result[i], expected) << i;
  }
  scale(3.0f, x, x);  // in place
  const auto scaled = x.download();
  for (size_t i = 0; i < x_values.size(); ++i) EXPECT_FLOAT_EQ(scaled[i], 3.0f * x_values[i]);
  EXPECT_NE(error_of([&] { scale(1.0f, x, y); }).find("different element counts"), std::string::npos);
}

}  // namespace
}  // namespace magicvo

namespace magicvo {
namespace {

// The exit crash: with a cold PoCL kernel cache, a process that ended with kernels still queued
// released their programs (and ran LLVM's static destructors) while PoCL's worker thread was still
// compiling one, and died with SIGSEGV after its last test passed (10 of 12 runs before the fix).
// Context's destructor now drains the queue first. This runs a test that leaves work queued, two
// times, each with an empty kernel cache (one run caught it 10 times in 12).
TEST(Teardown, AProcessLeavingWorkQueuedExitsCleanlyWithAColdKernelCache) {
  namespace fs = std::filesystem;
  const std::string self = fs::read_symlink("/proc/self/exe").string();
  for (int run = 0; run < 2; ++run) {
    const fs::path cache = fs::temp_directory_path() / fmt::format("magicvo-cold-cache-{}-{}", ::getpid(), run);
    fs::remove_all(cache);
    std::string output;
    const int status = testing::run_command(
        fmt::format("POCL_CACHE_DIR={} {} --gtest_filter=MagicVOModel.ShapesNamesAndSeededInitialisation", cache.string(),
                    self),
        output);
    fs::remove_all(cache);
    ASSERT_EQ(status, 0) << "run " << run << " (-1: ended by a signal):\n" << output;
  }
}

}  // namespace
}  // namespace magicvo

namespace magicvo {
namespace {

// A device whose work-groups hold at most 64 items (as some GPUs', or PoCL under
// POCL_MAX_WORK_GROUP_SIZE=64): the reductions take a smaller fixed tree instead of failing with
// CL_INVALID_WORK_GROUP_SIZE, and still sum exactly what the host sums.
TEST(Reductions, AdaptToADeviceWithSmallWorkGroups) {
  DeviceEntry small = device().info();
  small.max_work_group_size = 64;
  Context context(small);
  EXPECT_EQ(context.reduction_group(256), 64u);
  EXPECT_EQ(context.reduction_group(48), 32u);
  EXPECT_EQ(device().reduction_group(256), std::min<size_t>(256, [] {
              size_t g = 1;
              while (g * 2 <= device().info().max_work_group_size) g *= 2;
              return g;
            }()));
  const auto values = testing::random_values<float>(100003, 4);
  double host = 0;
  for (float v : values) host += double(v) * v;
  const auto tensor = Tensor<float>::from_host(context, {values.size()}, values);
  EXPECT_NEAR(sum_of_squares(tensor), host, 1e-5 * host);
  // bias_grad's tree too: (2, 3, 50) summed per channel.
  const auto dz_values = testing::random_values<float>(300, 5);
  auto dz = Tensor<float>::from_host(context, {2, 3, 50}, dz_values);
  Tensor<float> db(context, {3});
  bias_grad_accumulate<float>(dz, 2, 3, 50, db);
  const auto got = db.download();
  for (size_t c = 0; c < 3; ++c) {
    double want = 0;
    for (size_t n = 0; n < 2; ++n)
      for (size_t i = 0; i < 50; ++i) want += dz_values[(n * 3 + c) * 50 + i];
    EXPECT_NEAR(got[c], want, 1e-5 * (1 + std::abs(want))) << c;
  }
}

// sum_squares reads 16 elements at a time, from a block per group, in one of two walks (contiguous
// runs per item on CPU devices, interleaved vectors elsewhere): every length around the vector and
// group boundaries, at an offset that is not a multiple of 16, matches the host's double sum in
// both, and each walk repeats its own bits.
TEST(Reductions, SumOfSquaresMatchesTheHostAtEveryBoundaryInBothWalks) {
  for (bool cpu_walk : {true, false}) {
    DeviceEntry entry = device().info();
    entry.is_cpu = cpu_walk;
    Context context(entry);
    const auto values = testing::random_values<float>(1 << 21, 9);
    const auto tensor = Tensor<float>::from_host(context, {values.size()}, values);
    for (size_t n : {size_t(1), size_t(15), size_t(16), size_t(17), size_t(255), size_t(4095), size_t(4097),
                     size_t(65536 + 5), size_t(1 << 20), size_t((1 << 21) - 3)}) {
      for (size_t offset : {size_t(0), size_t(3)}) {
        if (offset + n > values.size()) continue;
        double host = 0;
        for (size_t i = offset; i < offset + n; ++i) host += double(values[i]) * values[i];
        const Tensor<float> part = tensor.view(offset, {n});
        const double got = sum_of_squares(part);
        EXPECT_NEAR(got, host, 1e-5 * host) << "n " << n << " offset " << offset << " cpu walk " << cpu_walk;
        EXPECT_EQ(got, sum_of_squares(part)) << "n " << n;
      }
    }
  }
}

// Every launch gets an explicit work-group shape within the device's and the kernel's limits:
// dimension 0 a power of two (its range rounded up to it), the others powers of two that divide
// their extents; and a kernel launched that way over a ragged range writes exactly its elements.
TEST(Launch, ChoosesWorkGroupsWithinTheLimitsAndRoundsOnlyDimensionZero) {
  auto check = [](Context& context, const cl::NDRange& global, std::vector<size_t> want_global,
                  std::vector<size_t> want_local) {
    cl::Kernel& kernel = context.kernel("elementwise", "scale", precision_options<float>());
    const auto [rounded, local] = context.work_shape(kernel, global);
    ASSERT_EQ(rounded.dimensions(), want_global.size());
    for (size_t d = 0; d < want_global.size(); ++d) {
      EXPECT_EQ(rounded[d], want_global[d]) << "dimension " << d;
      EXPECT_EQ(local[d], want_local[d]) << "dimension " << d;
    }
  };
  DeviceEntry small = device().info();
  small.max_work_group_size = 32;
  Context context(small);
  check(context, cl::NDRange(1000), {1024}, {32});
  check(context, cl::NDRange(3), {4}, {4});
  check(context, cl::NDRange(1000, 8), {1024, 8}, {32, 1});
  check(context, cl::NDRange(10, 8, 4), {16, 8, 4}, {16, 2, 1});
  check(context, cl::NDRange(3, 5, 7), {4, 5, 7}, {4, 1, 1});
  const size_t limit = std::min<size_t>(Context::kPreferredGroup, device().info().max_work_group_size);
  const auto [rounded, local] =
      device().work_shape(device().kernel("elementwise", "scale", precision_options<float>()), cl::NDRange(100000));
  EXPECT_LE(local[0], limit);
  EXPECT_EQ(rounded[0] % local[0], 0u);
  // A ragged range: the items past the end return, the rest scale their element.
  const auto values = testing::random_values<float>(1001, 3);
  auto x = Tensor<float>::from_host(context, {1001}, values);
  Tensor<float> whole(context, {1100});
  whole.fill(-1.0f);
  Tensor<float> y = whole.view(0, {1001});
  scale(2.0f, x, y);
  const auto got = whole.download();
  for (size_t i = 0; i < values.size(); ++i) ASSERT_EQ(got[i], 2.0f * values[i]) << i;
  for (size_t i = values.size(); i < got.size(); ++i) ASSERT_EQ(got[i], -1.0f) << "written past the end at " << i;
}

// The host GEMM's pool: every part runs once on its own thread, over many jobs of any part count,
// and a part's exception reaches the caller after the other parts have finished.
TEST(WorkerPool, RunsEachPartOnceOnItsOwnThreadAndRethrows) {
  WorkerPool pool(3);
  EXPECT_EQ(pool.threads(), 3u);
  for (int job = 0; job < 200; ++job) {
    const size_t parts = 1 + job % 3;
    std::vector<int> runs(3, 0);
    std::vector<std::thread::id> ids(3);
    pool.run(parts, [&](size_t part) {
      ++runs[part];
      ids[part] = std::this_thread::get_id();
    });
    for (size_t p = 0; p < 3; ++p) ASSERT_EQ(runs[p], p < parts ? 1 : 0) << "job " << job << " part " << p;
    EXPECT_EQ(ids[0], std::this_thread::get_id());
    for (size_t p = 1; p < parts; ++p) EXPECT_NE(ids[p], ids[0]);
  }
  std::atomic<int> finished{0};
  EXPECT_THROW(pool.run(3,
                        [&](size_t part) {
                          if (part == 1) throw std::runtime_error("part 1 failed");
                          ++finished;
                        }),
               std::runtime_error);
  EXPECT_EQ(finished.load(), 2);
  EXPECT_NE(testing::error_of([&] { pool.run(4, [](size_t) {}); }).find("4 parts for 3 threads"), std::string::npos);
}

}  // namespace
}  // namespace magicvo

namespace magicvo {
namespace {

// The library reads the environment in one place (core/runtime_options.cpp) and the MPI launcher's
// variables in another (dist/communicator.cpp): a getenv anywhere else in lib/, datasets/,
// trainers/ or api/ is an option nobody documented and no test can set.
TEST(RuntimeOptions, TheLibraryReadsTheEnvironmentOnlyThroughThem) {
  namespace fs = std::filesystem;
  const fs::path root = MAGICVO_SOURCE_DIR;
  const std::set<std::string> allowed = {"lib/core/runtime_options.cpp", "lib/dist/communicator.cpp"};
  std::vector<std::string> readers;
  size_t files = 0;
  for (const char* layer : {"lib", "datasets", "trainers", "api"})
    for (const auto& entry : fs::recursive_directory_iterator(root / layer)) {
      const std::string extension = entry.path().extension().string();
      if (!entry.is_regular_file() || (extension != ".cpp" && extension != ".hpp" && extension != ".inc")) continue;
      ++files;
      std::ifstream file(entry.path());
      const std::string text((std::istreambuf_iterator<char>(file)), std::istreambuf_iterator<char>());
      const std::string relative = fs::relative(entry.path(), root).string();
      if (text.find("getenv(") != std::string::npos && !allowed.count(relative)) readers.push_back(relative);
    }
  EXPECT_GT(files, 100u) << "the source tree was not found under " << root;
  EXPECT_TRUE(readers.empty()) << "getenv outside core/runtime_options.cpp: " << fmt::format("{}", fmt::join(readers, ", "));
}

// The variables of the library's table (runtime_variables) are exactly the rows of the table under
// docs/environment.md's heading "Options of the library": a variable added to one and not the
// other fails here.
TEST(RuntimeOptions, EveryVariableIsDocumented) {
  std::ifstream file(std::string(MAGICVO_SOURCE_DIR) + "/docs/environment.md");
  ASSERT_TRUE(file) << "docs/environment.md is missing";
  std::set<std::string> documented;
  bool in_section = false;
  const std::regex row(R"(^\| `([A-Z][A-Z0-9_]*)` \|)");
  for (std::string line; std::getline(file, line);) {
    if (line.rfind("#", 0) == 0) in_section = line.find("Options of the library") != std::string::npos;
    std::smatch match;
    if (in_section && std::regex_search(line, match, row)) documented.insert(match[1]);
  }
  std::set<std::string> known;
  for (const auto& variable : runtime_variables()) known.insert(variable.name);
  EXPECT_EQ(documented, known) << "docs/environment.md's table and core/runtime_options.cpp's differ";
}

}  // namespace
}  // namespace magicvo
