// `magicvo tune`'s parts (lib/blas/gemm_tuning.hpp): the search space against CLBlast's
// constraints, the tuning file's validation, the count of parameter switches a step needs, a
// search on real shapes, and a loaded file whose sets run (CLBlast's own RetrieveParameters tells
// which) and give products within the dot-product bound of a double-precision reference.
#include <gtest/gtest.h>

#include <clblast.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <optional>
#include <fstream>

#include <fmt/format.h>

#include "core/runtime_options.hpp"
#include "blas/gemm.hpp"
#include "blas/gemm_tuning.hpp"
#include "core/error.hpp"
#include "test_support.hpp"

namespace magicvo {
namespace {

namespace fs = std::filesystem;

// The GEMMs of these tests run on CLBlast whatever backend the suite runs under, with the
// tuning file of the runtime options replaced by one of the test's; both are restored at the end.
class GemmTuningTest : public ::testing::Test {
 protected:
  void SetUp() override {
    context_ = &testing::device();
    folder_ = fs::temp_directory_path() / ("magicvo-tuning-" + std::to_string(::getpid()));
    fs::create_directories(folder_);
    file_ = (folder_ / "gemm-tuning.json").string();
    RuntimeOptions options = runtime_options();
    options.gemm_backend = "clblast";
    options.gemm_tuning_file = file_;
    options_.emplace(options);
    reload_gemm_tuning(*context_);
  }
  void TearDown() override {
    options_.reset();
    fs::remove_all(folder_);
    reload_gemm_tuning(*context_);
  }
  void write(const std::string& text) { std::ofstream(file_) << text; }

  Context* context_ = nullptr;
  std::optional<ScopedRuntimeOptions> options_;
  std::string file_;
  fs::path folder_;
};

std::unordered_map<std::string, size_t> retrieve(Context& context, const std::string& kernel) {
  std::unordered_map<std::string, size_t> parameters;
  EXPECT_EQ(clblast::RetrieveParameters(context.device()(), kernel, clblast::Precision::kSingle, parameters),
            clblast::StatusCode::kSuccess);
  return parameters;
}

std::unordered_map<std::string, size_t> unordered(const std::map<std::string, size_t>& parameters) {
  return {parameters.begin(), parameters.end()};
}

// C = A·B on the device (row-major, packed, float32) against a double product: the largest error
// over the bound (k + 2)·u·Σ|a||b| (Higham), u = 2^-24.
double error_over_bound(Context& context, const GemmShape& s, uint32_t seed) {
  const auto a_host = testing::random_values<float>(s.m * s.k, seed), b_host = testing::random_values<float>(s.k * s.n, seed + 1);
  auto a = Tensor<float>::from_host(context, {a_host.size()}, a_host);
  auto b = Tensor<float>::from_host(context, {b_host.size()}, b_host);
  Tensor<float> c(context, {s.m * s.n});
  gemm(s.trans_a ? Transpose::kYes : Transpose::kNo, s.trans_b ? Transpose::kYes : Transpose::kNo, s.m, s.n, s.k, 1.0f,
       a, s.trans_a ? s.m : s.k, b, s.trans_b ? s.k : s.n, 0.0f, c, s.n);
  const auto got = c.download();
  double worst = 0;
  for (size_t i = 0; i < s.m; ++i)
    for (size_t j = 0; j < s.n; ++j) {
      double exact = 0, magnitude = 0;
      for (size_t p = 0; p < s.k; ++p) {
        const double x = s.trans_a ? a_host[p * s.m + i] : a_host[i * s.k + p];
        const double y = s.trans_b ? b_host[j * s.k + p] : b_host[p * s.n + j];
        exact += x * y;
        magnitude += std::abs(x * y);
      }
      const double bound = double(s.k + 2) * std::ldexp(1.0, -24) * magnitude + 1e-30;
      worst = std::max(worst, std::abs(got[i * s.n + j] - exact) / bound);
    }
  return worst;
}

// Sets unlike the defaults with small tiles; each new set costs PoCL a build of CLBlast's program
// (about 25 s on two cores), so the tests share these two.
GemmKernelChoice small_indirect() {
  return {"Xgemm", {{"GEMMK", 0}, {"KREG", 1}, {"KWG", 16}, {"KWI", 2}, {"MDIMA", 8}, {"MDIMC", 8}, {"MWG", 32},
                    {"NDIMB", 8}, {"NDIMC", 8}, {"NWG", 32}, {"SA", 0}, {"SB", 0}, {"STRM", 0}, {"STRN", 0},
                    {"VWM", 4}, {"VWN", 4}}};
}
GemmKernelChoice small_direct() {
  return {"XgemmDirect", {{"KWID", 2}, {"MDIMAD", 8}, {"MDIMCD", 8}, {"NDIMBD", 8}, {"NDIMCD", 8}, {"PADA", 1},
                          {"PADB", 1}, {"VWMD", 2}, {"VWND", 2}, {"WGD", 16}}};
}


TEST_F(GemmTuningTest, TheSearchSpaceHonoursTheTilingRulesAndTheDeviceLimits) {
  const GemmLimits small{64, 16384};
  const auto candidates = gemm_candidates(small, 7);
  ASSERT_GT(candidates.size(), 100u);
  EXPECT_EQ(candidates, gemm_candidates(small, 7)) << "the same seed gives the same order";
  EXPECT_NE(candidates, gemm_candidates(small, 8));
  size_t direct = 0;
  for (const auto& c : candidates) {
    const auto& p = c.parameters;
    if (c.kernel == "Xgemm") {
      EXPECT_LE(p.at("MDIMC") * p.at("NDIMC"), 64u) << c.to_string();
      EXPECT_LE((p.at("SA") * p.at("MWG") + p.at("SB") * p.at("NWG")) * p.at("KWG") * 4, 16384u) << c.to_string();
      EXPECT_EQ(p.at("MWG") % (p.at("MDIMC") * p.at("VWM")), 0u) << c.to_string();
    } else {
      ++direct;
      EXPECT_LE(p.at("MDIMCD") * p.at("NDIMCD"), 64u) << c.to_string();
      EXPECT_EQ(p.at("WGD") % (p.at("NDIMBD") * p.at("VWND")), 0u) << c.to_string();
    }
  }
  EXPECT_GT(direct, 10u);
  EXPECT_GT(candidates.size() - direct, 10u);

  // Sets that break a rule are named by it.
  GemmKernelChoice pinned{"Xgemm", {{"GEMMK", 0}, {"KREG", 1}, {"KWG", 32}, {"KWI", 2}, {"MDIMA", 8}, {"MDIMC", 8},
                                    {"MWG", 64}, {"NDIMB", 8}, {"NDIMC", 8}, {"NWG", 64}, {"SA", 1}, {"SB", 1},
                                    {"STRM", 0}, {"STRN", 0}, {"VWM", 8}, {"VWN", 8}}};
  const GemmLimits roomy{1024, 65536};
  EXPECT_EQ(gemm_choice_problem(pinned, roomy), "");
  auto broken = pinned;
  broken.parameters["MWG"] = 48;
  EXPECT_NE(gemm_choice_problem(broken, roomy).find("MWG must be a multiple of MDIMC·VWM"), std::string::npos);
  broken = pinned;
  broken.parameters["KWG"] = 128;  // (64 + 64) · 128 floats = 64 KiB
  broken.parameters["KWI"] = 2;
  EXPECT_NE(gemm_choice_problem(broken, {1024, 32768}).find("local memory"), std::string::npos);
  EXPECT_NE(gemm_choice_problem(pinned, {32, 65536}).find("work-group size 32"), std::string::npos);
  broken = pinned;
  broken.parameters.erase("VWN");
  EXPECT_NE(gemm_choice_problem(broken, roomy).find("'VWN' is missing"), std::string::npos);
  broken = pinned;
  broken.parameters["WGD"] = 8;
  EXPECT_NE(gemm_choice_problem(broken, roomy).find("'WGD' is not a parameter of Xgemm"), std::string::npos);
}

TEST_F(GemmTuningTest, MistakesInTheFileAreNamed) {
  auto error_for = [&](const std::string& text) {
    write(text);
    return testing::error_of([&] { read_gemm_tuning(file_); });
  };
  EXPECT_EQ(testing::error_of([&] { EXPECT_TRUE(read_gemm_tuning(file_).empty()); }), "") << "no file: no entries";
  EXPECT_NE(error_for("{ not json").find(file_ + ": not valid JSON"), std::string::npos);
  EXPECT_NE(error_for(R"({"format": "other", "devices": []})").find("key 'format' must be"), std::string::npos);
  const std::string head = R"({"format": "magicvo-gemm-tuning 1", "devices": [{"platform": "P", "driver": "1", )";
  EXPECT_NE(error_for(head + R"("classes": []}]})").find("devices[0]: key 'device' is missing"), std::string::npos);
  const std::string device = head + R"("device": "D", "classes": [{"trans_a": false, "trans_b": true, "batched": false,
      "m_log2": 4, "n_log2": 12, "k_log2": 9, "tuned_ms": 1, "default_ms": 2, "kernel": "XgemmDirect", "parameters": )";
  const std::string direct = R"("KWID": 2, "MDIMAD": 8, "MDIMCD": 8, "NDIMBD": 8, "NDIMCD": 8, "PADA": 1, "PADB": 1, "VWMD": 4, "VWND": 2)";
  EXPECT_EQ(error_for(device + "{" + direct + R"(, "WGD": 32}}]}]})"), "");
  EXPECT_NE(error_for(device + "{" + direct + R"(, "WGD": 36}}]}]})").find("classes[0]: WGD must be a multiple of"),
            std::string::npos);
  EXPECT_NE(error_for(device + "{" + direct + R"(, "WGD": -32}}]}]})").find("parameter 'WGD' = -32 is not a whole number"),
            std::string::npos);
  EXPECT_NE(error_for(device + "{" + direct + R"(, "WGD": 32, "FOO": 1}}]}]})").find("'FOO' is not a parameter"),
            std::string::npos);
  // A broken file stops the GEMMs that would load it, naming it.
  write("[1, 2");
  EXPECT_NE(testing::error_of([&] { reload_gemm_tuning(*context_); }).find(file_), std::string::npos);
  fs::remove(file_);
}

TEST_F(GemmTuningTest, AStepPaysOneOverrideForEachKernelItsSwitchesChange) {
  // Small products: each runs XgemmDirect by default (m·n·k below any database threshold's cube).
  const GemmShape a{false, false, 16, 8, 4, 1, false}, b{false, true, 4, 4, 4, 1, false};
  ASSERT_FALSE(shape_class(a) == shape_class(b));
  const GemmKernelChoice direct = small_direct(), indirect = small_indirect();  // counted, never run
  EXPECT_EQ(gemm_overrides_per_step(*context_, {a, b, a, b}, {}), 0u);
  // a's direct set and b's default direct set take turns in one kernel: one override each.
  EXPECT_EQ(gemm_overrides_per_step(*context_, {a, b, a, b}, {{shape_class(a), direct}}), 4u);
  EXPECT_EQ(gemm_overrides_per_step(*context_, {a, a, b, b}, {{shape_class(a), direct}}), 2u);
  // a's indirect set stays in its kernel; the routine's switch turns at each change of class.
  EXPECT_EQ(gemm_overrides_per_step(*context_, {a, b, a, b}, {{shape_class(a), indirect}}), 4u);
  EXPECT_EQ(gemm_overrides_per_step(*context_, {a, a, b, b}, {{shape_class(a), indirect}}), 2u);
  // Both classes tuned to the same direct set: nothing to switch.
  EXPECT_EQ(gemm_overrides_per_step(*context_, {a, b, a, b}, {{shape_class(a), direct}, {shape_class(b), direct}}), 0u);
}

TEST_F(GemmTuningTest, ALoadedFileRunsEachClassWithItsSetWithinTheReferenceBound) {
  const GemmKernelChoice direct = small_direct();
  // On a device whose work-groups are smaller than the indirect kernel's helpers need (PoCL
  // limited to 64 in CI), the large class gets the direct set too.
  const bool indirect_runs = gemm_choice_problem(small_indirect(), gemm_limits(*context_)).empty();
  const GemmKernelChoice indirect = indirect_runs ? small_indirect() : direct;
  if (!indirect_runs)
    EXPECT_NE(gemm_choice_problem(small_indirect(), gemm_limits(*context_)).find("indirect kernel's helpers"),
              std::string::npos);
  ASSERT_EQ(gemm_choice_problem(direct, gemm_limits(*context_)), "");
  const GemmShape large{false, false, 129, 65, 257, 1, false}, small{false, true, 31, 30, 45, 1, false},
      other{true, true, 7, 9, 11, 1, false};
  ASSERT_EQ(gemm_tuning(*context_), default_gemm_tuning(*context_));
  error_over_bound(*context_, other, 1);
  const auto default_direct = retrieve(*context_, "XgemmDirect");
  ASSERT_NE(default_direct, unordered(direct.parameters));

  DeviceGemmTuning entry{context_->info().platform_name, context_->info().name, context_->info().driver_version, {}};
  entry.classes.push_back({shape_class(large), indirect, 1e-3, 2e-3, {{large, 1}}});
  entry.classes.push_back({shape_class(small), direct, 1e-3, 2e-3, {{small, 1}}});
  DeviceGemmTuning stranger = entry;
  stranger.device = "another device";
  write_gemm_tuning(file_, stranger);
  write_gemm_tuning(file_, entry);
  ASSERT_EQ(read_gemm_tuning(file_).size(), 2u) << "each device keeps its entry";
  reload_gemm_tuning(*context_);
  ASSERT_EQ(gemm_tuning(*context_), GemmTuning::kTuned);

  EXPECT_LE(error_over_bound(*context_, large, 2), 1.0);
  EXPECT_EQ(retrieve(*context_, indirect.kernel), unordered(indirect.parameters));
  if (indirect_runs)
    EXPECT_EQ(retrieve(*context_, "GemmRoutine").at("XGEMM_MIN_INDIRECT_SIZE"), 0u) << "the indirect kernel, forced";
  EXPECT_LE(error_over_bound(*context_, small, 3), 1.0);
  EXPECT_EQ(retrieve(*context_, "XgemmDirect"), unordered(direct.parameters));
  EXPECT_LE(error_over_bound(*context_, other, 4), 1.0);
  EXPECT_EQ(retrieve(*context_, "XgemmDirect"), default_direct) << "an untuned class runs the default";
}

TEST_F(GemmTuningTest, ASearchKeepsOnlyCorrectSetsThatSaveTime) {
  // A narrow product like conv1's at the demo's size, and a square one, each tried with a set whose
  // tiles do not divide (WGD = 24 is no multiple of MDIMCD·VWMD = 16: CLBlast builds it, and it
  // computes the narrow product right and the square one wrong), then with the two small sets.
  const GemmShape narrow{false, false, 16, 4096, 150, 1, false}, square{false, true, 64, 64, 64, 1, false};
  GemmKernelChoice broken = small_direct();
  broken.parameters["WGD"] = 24;
  ASSERT_NE(gemm_choice_problem(broken, gemm_limits(*context_)), "");
  std::vector<std::string> lines;
  TuneOptions options;
  options.seconds = 600;
  options.candidates = {broken, small_indirect(), small_direct()};
  options.progress = [&](const std::string& line) { lines.push_back(line); };
  const DeviceGemmTuning result = tune_gemm(*context_, {narrow, square, narrow}, options);
  EXPECT_TRUE(result.matches(context_->info()));
  size_t tried = 0, rejected = 0;
  for (const auto& line : lines) {  // a line per set tried names it
    tried += line.find("GEMMK=") != std::string::npos || line.find("KWID=") != std::string::npos;
    rejected += line.find("rejected XgemmDirect") != std::string::npos && line.find("WGD=24") != std::string::npos &&
                line.find("WGD must be a multiple of MDIMCD·VWMD") != std::string::npos;
  }
  std::string log;
  for (const auto& line : lines) log += line + "\n";
  EXPECT_EQ(tried, 6u) << "three sets for each of the two classes\n" << log;
  EXPECT_EQ(rejected, 2u) << "the broken set, in both classes\n" << log;
  for (const auto& kept : result.classes) {
    EXPECT_EQ(gemm_choice_problem(kept.choice, gemm_limits(*context_)), "") << kept.choice.to_string();
    EXPECT_LT(kept.tuned_seconds, options.keep_below * kept.default_seconds) << kept.shape_class.to_string();
    ASSERT_FALSE(kept.shapes.empty());
    EXPECT_EQ(shape_class(kept.shapes[0].first), kept.shape_class);
    if (kept.shape_class == shape_class(narrow)) EXPECT_EQ(kept.shapes[0].second, 2u) << "it runs twice a step";
  }
  write_gemm_tuning(file_, result);
  reload_gemm_tuning(*context_);
  EXPECT_LE(error_over_bound(*context_, narrow, 5), 1.0);
  EXPECT_LE(error_over_bound(*context_, square, 6), 1.0);
}

TEST_F(GemmTuningTest, TheCommandRecordsTheStepWritesTheFileAndTimesTheStepBothWays) {
  // No search time: every class's default is measured, nothing is tried, the entry has no classes.
  std::string output;
  const int status = testing::run_command(
      fmt::format("{} tune --config {}/configs/tiny.yaml --batch 1 --steps 2 --minutes 0 -o {}", MAGICVO_CLI_PATH,
                  MAGICVO_SOURCE_DIR, file_),
      output);
  ASSERT_EQ(status, 0) << output;
  const auto entries = read_gemm_tuning(file_);
  ASSERT_EQ(entries.size(), 1u);
  EXPECT_TRUE(entries[0].matches(context_->info())) << output;
  EXPECT_TRUE(entries[0].classes.empty());
  EXPECT_NE(output.find("kept 0 of "), std::string::npos) << output;
  EXPECT_NE(output.find("training step ("), std::string::npos) << output;
  EXPECT_NE(testing::run_command(fmt::format("{} tune --config {}/configs/tiny.yaml --minutes 0 -o {}/no/such/folder/x "
                                             "--batch 1 --steps 1 2>&1", MAGICVO_CLI_PATH, MAGICVO_SOURCE_DIR, "/proc"),
                                 output),
            0);
  EXPECT_NE(output.find("GEMM tuning file /proc/no/such/folder/x"), std::string::npos) << output;
}

}  // namespace
}  // namespace magicvo
