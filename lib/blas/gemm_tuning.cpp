#include "blas/gemm_tuning.hpp"

#include <clblast.h>
#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>
#include <random>
#include <tuple>
#include <unordered_map>

#include "blas/gemm.hpp"
#include "core/runtime_options.hpp"
#include "core/error.hpp"
#include "io/output_file.hpp"

namespace magicvo {

namespace {

int ceil_log2(size_t x) {
  int bits = 0;
  while ((size_t(1) << bits) < x) ++bits;
  return bits;
}

const std::vector<std::string> kXgemmNames = {"GEMMK", "KREG", "KWG", "KWI", "MDIMA", "MDIMC", "MWG", "NDIMB",
                                              "NDIMC", "NWG",  "SA",  "SB",  "STRM",  "STRN",  "VWM", "VWN"};
const std::vector<std::string> kDirectNames = {"KWID", "MDIMAD", "MDIMCD", "NDIMBD", "NDIMCD",
                                               "PADA", "PADB",   "VWMD",   "VWND",   "WGD"};

const std::vector<std::string>* names_of(const std::string& kernel) {
  if (kernel == "Xgemm") return &kXgemmNames;
  if (kernel == "XgemmDirect") return &kDirectNames;
  return nullptr;
}

bool is_vector_width(size_t v) { return v == 1 || v == 2 || v == 4 || v == 8 || v == 16; }

// "" or the first of `checks` that fails: {holds, what the constraint says}.
std::string first_failure(std::initializer_list<std::pair<bool, std::string>> checks) {
  for (const auto& [holds, what] : checks)
    if (!holds) return what;
  return "";
}

// x is a multiple of y (y > 0).
bool multiple(size_t x, size_t y) { return y > 0 && x % y == 0; }
// x is a multiple of (a·b)/c, with a·b divisible by c.
bool multiple_of_ratio(size_t x, size_t a, size_t b, size_t c) {
  return c > 0 && (a * b) % c == 0 && multiple(x, a * b / c);
}

constexpr size_t kFloatBytes = 4;  // the tuned precision (float32)

}  // namespace

bool GemmShape::operator<(const GemmShape& o) const {
  return std::tie(trans_a, trans_b, m, n, k, batch, is_double) <
         std::tie(o.trans_a, o.trans_b, o.m, o.n, o.k, o.batch, o.is_double);
}

bool GemmShapeClass::operator<(const GemmShapeClass& o) const {
  return std::tie(trans_a, trans_b, batched, m_log2, n_log2, k_log2) <
         std::tie(o.trans_a, o.trans_b, o.batched, o.m_log2, o.n_log2, o.k_log2);
}

std::string GemmShapeClass::to_string() const {
  return fmt::format("{}{}{} m<={} n<={} k<={}", trans_a ? 'T' : 'N', trans_b ? 'T' : 'N', batched ? " batched" : "",
                     size_t(1) << m_log2, size_t(1) << n_log2, size_t(1) << k_log2);
}

GemmShapeClass shape_class(const GemmShape& s) {
  return {s.trans_a, s.trans_b, s.batch > 1, ceil_log2(s.m), ceil_log2(s.n), ceil_log2(s.k)};
}

std::string GemmKernelChoice::to_string() const {
  std::string text = kernel;
  for (const auto& [name, value] : parameters) text += fmt::format(" {}={}", name, value);
  return text;
}

GemmLimits gemm_limits(Context& context) {
  GemmLimits limits{context.info().max_work_group_size, size_t(context.device().getInfo<CL_DEVICE_LOCAL_MEM_SIZE>()), 0};
  // Each helper's work-group: the product of its local-size parameters.
  const std::pair<const char*, std::vector<const char*>> helpers[] = {{"Copy", {"COPY_DIMX", "COPY_DIMY"}},
                                                                       {"Pad", {"PAD_DIMX", "PAD_DIMY"}},
                                                                       {"Transpose", {"TRA_DIM", "TRA_DIM"}},
                                                                       {"Padtranspose", {"PADTRA_TILE", "PADTRA_TILE"}}};
  for (const auto& [kernel, dimensions] : helpers) {
    std::unordered_map<std::string, size_t> parameters;
    if (clblast::RetrieveParameters(context.device()(), kernel, clblast::Precision::kSingle, parameters) !=
        clblast::StatusCode::kSuccess)
      continue;
    size_t threads = 1;
    for (const char* d : dimensions) threads *= parameters.count(d) ? parameters.at(d) : 1;
    limits.indirect_helper_work_group = std::max(limits.indirect_helper_work_group, threads);
  }
  return limits;
}

std::string gemm_choice_problem(const GemmKernelChoice& choice, const GemmLimits& limits) {
  const auto* names = names_of(choice.kernel);
  if (!names) return fmt::format("kernel '{}' is not one of: Xgemm, XgemmDirect", choice.kernel);
  for (const auto& [name, value] : choice.parameters)
    if (std::find(names->begin(), names->end(), name) == names->end())
      return fmt::format("'{}' is not a parameter of {}", name, choice.kernel);
  for (const auto& name : *names)
    if (!choice.parameters.count(name)) return fmt::format("{} parameter '{}' is missing", choice.kernel, name);
  auto p = [&](const char* name) { return choice.parameters.at(name); };
  if (choice.kernel == "Xgemm") {
    const size_t threads = p("MDIMC") * p("NDIMC");
    const size_t local = (p("SA") * p("KWG") * p("MWG") + p("SB") * p("KWG") * p("NWG")) * kFloatBytes;
    return first_failure({
        {p("GEMMK") == 0 && p("KREG") == 1, "GEMMK must be 0 and KREG 1 (the 2D register-tiled variant is not searched)"},
        {p("SA") <= 1 && p("SB") <= 1 && p("STRM") <= 1 && p("STRN") <= 1, "SA, SB, STRM and STRN must be 0 or 1"},
        {is_vector_width(p("VWM")) && is_vector_width(p("VWN")), "VWM and VWN must be 1, 2, 4, 8 or 16"},
        {multiple(p("KWG"), p("KWI")), "KWG must be a multiple of KWI"},
        {multiple(p("MWG"), p("MDIMC") * p("VWM")), "MWG must be a multiple of MDIMC·VWM"},
        {multiple(p("NWG"), p("NDIMC") * p("VWN")), "NWG must be a multiple of NDIMC·VWN"},
        {multiple(p("MWG"), p("MDIMA") * p("VWM")), "MWG must be a multiple of MDIMA·VWM"},
        {multiple(p("NWG"), p("NDIMB") * p("VWN")), "NWG must be a multiple of NDIMB·VWN"},
        {multiple_of_ratio(p("KWG"), p("MDIMC"), p("NDIMC"), p("MDIMA")), "KWG must be a multiple of MDIMC·NDIMC/MDIMA"},
        {multiple_of_ratio(p("KWG"), p("MDIMC"), p("NDIMC"), p("NDIMB")), "KWG must be a multiple of MDIMC·NDIMC/NDIMB"},
        {threads <= limits.max_work_group_size,
         fmt::format("MDIMC·NDIMC = {} exceeds the device's work-group size {}", threads, limits.max_work_group_size)},
        {limits.indirect_helper_work_group <= limits.max_work_group_size,
         fmt::format("the indirect kernel's helpers run work-groups of {} (CLBlast's database), the device offers {}",
                     limits.indirect_helper_work_group, limits.max_work_group_size)},
        {local <= limits.local_memory_bytes,
         fmt::format("local memory (SA·KWG·MWG + SB·KWG·NWG floats) = {} bytes exceeds the device's {}", local,
                     limits.local_memory_bytes)},
    });
  }
  const size_t threads = p("MDIMCD") * p("NDIMCD");
  const size_t local = p("WGD") * (2 * p("WGD") + p("PADA") + p("PADB")) * kFloatBytes;
  return first_failure({
      {p("PADA") <= 1 && p("PADB") <= 1, "PADA and PADB must be 0 or 1"},
      {is_vector_width(p("VWMD")) && is_vector_width(p("VWND")), "VWMD and VWND must be 1, 2, 4, 8 or 16"},
      {multiple(p("WGD"), p("KWID")), "WGD must be a multiple of KWID"},
      {multiple(p("WGD"), p("MDIMCD") * p("VWMD")), "WGD must be a multiple of MDIMCD·VWMD"},
      {multiple(p("WGD"), p("NDIMCD") * p("VWND")), "WGD must be a multiple of NDIMCD·VWND"},
      {multiple(p("WGD"), p("MDIMAD") * p("VWMD")), "WGD must be a multiple of MDIMAD·VWMD"},
      {multiple(p("WGD"), p("NDIMBD") * p("VWND")), "WGD must be a multiple of NDIMBD·VWND"},
      {multiple_of_ratio(p("WGD"), p("MDIMCD"), p("NDIMCD"), p("MDIMAD")), "WGD must be a multiple of MDIMCD·NDIMCD/MDIMAD"},
      {multiple_of_ratio(p("WGD"), p("MDIMCD"), p("NDIMCD"), p("NDIMBD")), "WGD must be a multiple of MDIMCD·NDIMCD/NDIMBD"},
      {threads <= limits.max_work_group_size,
       fmt::format("MDIMCD·NDIMCD = {} exceeds the device's work-group size {}", threads, limits.max_work_group_size)},
      {local <= limits.local_memory_bytes,
       fmt::format("local memory (WGD·(2·WGD + PADA + PADB) floats) = {} bytes exceeds the device's {}", local,
                   limits.local_memory_bytes)},
  });
}

std::vector<GemmKernelChoice> gemm_candidates(const GemmLimits& limits, uint64_t seed) {
  // The value ranges of CLBlast's own random-search tuner (its variation 2), minus the 2D-register
  // variant, and with strided access off (STRM, STRN: never better in CLBlast's database on CPUs or GPUs alike).
  std::vector<GemmKernelChoice> indirect, direct;
  const size_t tiles[] = {16, 32, 64, 128}, depths[] = {16, 32}, threads[] = {8, 16, 32}, widths[] = {1, 2, 4, 8};
  for (size_t mwg : tiles)
    for (size_t nwg : tiles)
      for (size_t kwg : depths)
        for (size_t mdimc : threads)
          for (size_t ndimc : threads)
            for (size_t mdima : threads)
              for (size_t ndimb : threads)
                for (size_t vwm : widths)
                  for (size_t vwn : widths)
                    for (size_t sa : {0, 1})
                      for (size_t sb : {0, 1}) {
                        GemmKernelChoice c{"Xgemm",
                                           {{"GEMMK", 0}, {"KREG", 1}, {"KWG", kwg}, {"KWI", 2}, {"MDIMA", mdima},
                                            {"MDIMC", mdimc}, {"MWG", mwg}, {"NDIMB", ndimb}, {"NDIMC", ndimc},
                                            {"NWG", nwg}, {"SA", sa}, {"SB", sb}, {"STRM", 0}, {"STRN", 0},
                                            {"VWM", vwm}, {"VWN", vwn}}};
                        if (gemm_choice_problem(c, limits).empty()) indirect.push_back(std::move(c));
                      }
  for (size_t wgd : {8, 16, 32, 64})
    for (size_t mdimcd : threads)
      for (size_t ndimcd : threads)
        for (size_t mdimad : threads)
          for (size_t ndimbd : threads)
            for (size_t kwid : {2, 8})
              for (size_t vwmd : widths)
                for (size_t vwnd : widths) {
                  GemmKernelChoice c{"XgemmDirect",
                                     {{"KWID", kwid}, {"MDIMAD", mdimad}, {"MDIMCD", mdimcd}, {"NDIMBD", ndimbd},
                                      {"NDIMCD", ndimcd}, {"PADA", 1}, {"PADB", 1}, {"VWMD", vwmd}, {"VWND", vwnd},
                                      {"WGD", wgd}}};
                  if (gemm_choice_problem(c, limits).empty()) direct.push_back(std::move(c));
                }
  std::mt19937_64 random(seed);
  std::shuffle(indirect.begin(), indirect.end(), random);
  std::shuffle(direct.begin(), direct.end(), random);
  std::vector<GemmKernelChoice> all;
  for (size_t i = 0; i < std::max(indirect.size(), direct.size()); ++i) {
    if (i < indirect.size()) all.push_back(indirect[i]);
    if (i < direct.size()) all.push_back(direct[i]);
  }
  return all;
}

bool DeviceGemmTuning::matches(const DeviceEntry& entry) const {
  return platform == entry.platform_name && device == entry.name && driver == entry.driver_version;
}

std::string gemm_tuning_file() {
  return runtime_options().gemm_tuning_file;
}

namespace {

constexpr const char* kFormat = "magicvo-gemm-tuning 1";

nlohmann::json to_json(const DeviceGemmTuning& entry) {
  nlohmann::json classes = nlohmann::json::array();
  for (const auto& c : entry.classes) {
    nlohmann::json shapes = nlohmann::json::array();
    for (const auto& [s, count] : c.shapes) shapes.push_back({s.m, s.n, s.k, s.batch, count});
    classes.push_back({{"class", c.shape_class.to_string()},
                       {"trans_a", c.shape_class.trans_a},
                       {"trans_b", c.shape_class.trans_b},
                       {"batched", c.shape_class.batched},
                       {"m_log2", c.shape_class.m_log2},
                       {"n_log2", c.shape_class.n_log2},
                       {"k_log2", c.shape_class.k_log2},
                       {"kernel", c.choice.kernel},
                       {"parameters", c.choice.parameters},
                       {"tuned_ms", c.tuned_seconds * 1e3},
                       {"default_ms", c.default_seconds * 1e3},
                       {"shapes_m_n_k_batch_count", shapes}});
  }
  return {{"platform", entry.platform}, {"device", entry.device}, {"driver", entry.driver}, {"classes", classes}};
}

// A value of `object` at `key`, of type T; a missing key or another type throws `where` + the key.
template <typename T>
T field(const nlohmann::json& object, const char* key, const std::string& where) {
  if (!object.is_object() || !object.contains(key)) fail("{}: key '{}' is missing", where, key);
  try {
    return object.at(key).get<T>();
  } catch (const nlohmann::json::exception&) {
    fail("{}: key '{}' has the wrong type ({})", where, key, object.at(key).dump());
  }
}

DeviceGemmTuning from_json(const nlohmann::json& j, const std::string& where) {
  DeviceGemmTuning entry;
  entry.platform = field<std::string>(j, "platform", where);
  entry.device = field<std::string>(j, "device", where);
  entry.driver = field<std::string>(j, "driver", where);
  const auto classes = field<nlohmann::json>(j, "classes", where);
  if (!classes.is_array()) fail("{}: key 'classes' must be a list", where);
  // Limits are not known here (the device may not be this machine's): only completeness and the
  // tiling constraints are checked; a set too large for the device fails at its first GEMM.
  const GemmLimits unlimited{std::numeric_limits<size_t>::max(), std::numeric_limits<size_t>::max(), 0};
  for (size_t i = 0; i < classes.size(); ++i) {
    const std::string at = fmt::format("{}, classes[{}]", where, i);
    TunedGemmClass c;
    c.shape_class = {field<bool>(classes[i], "trans_a", at), field<bool>(classes[i], "trans_b", at),
                     field<bool>(classes[i], "batched", at),  field<int>(classes[i], "m_log2", at),
                     field<int>(classes[i], "n_log2", at),    field<int>(classes[i], "k_log2", at)};
    for (int bits : {c.shape_class.m_log2, c.shape_class.n_log2, c.shape_class.k_log2})
      if (bits < 0 || bits > 40) fail("{}: a log2 size of {} is out of range 0..40", at, bits);
    c.choice.kernel = field<std::string>(classes[i], "kernel", at);
    const auto parameters = field<nlohmann::json>(classes[i], "parameters", at);
    if (!parameters.is_object()) fail("{}: key 'parameters' must be a mapping of names to whole numbers", at);
    for (const auto& [name, value] : parameters.items()) {
      if (!value.is_number_unsigned()) fail("{}: parameter '{}' = {} is not a whole number", at, name, value.dump());
      c.choice.parameters[name] = value.get<size_t>();
    }
    if (const std::string problem = gemm_choice_problem(c.choice, unlimited); !problem.empty())
      fail("{}: {}", at, problem);
    c.tuned_seconds = field<double>(classes[i], "tuned_ms", at) / 1e3;
    c.default_seconds = field<double>(classes[i], "default_ms", at) / 1e3;
    entry.classes.push_back(std::move(c));
  }
  return entry;
}

nlohmann::json read_json(const std::string& path) {
  std::ifstream in(path);
  if (!in) fail("GEMM tuning file {}: cannot be read", path);
  try {
    return nlohmann::json::parse(in);
  } catch (const nlohmann::json::parse_error& error) {
    fail("GEMM tuning file {}: not valid JSON: {}", path, error.what());
  }
}

}  // namespace

std::vector<DeviceGemmTuning> read_gemm_tuning(const std::string& path) {
  std::vector<DeviceGemmTuning> entries;
  if (!std::filesystem::exists(path)) return entries;
  const nlohmann::json j = read_json(path);
  if (!j.is_object() || j.value("format", std::string()) != kFormat)
    fail("GEMM tuning file {}: key 'format' must be \"{}\"", path, kFormat);
  const auto devices = field<nlohmann::json>(j, "devices", "GEMM tuning file " + path);
  if (!devices.is_array()) fail("GEMM tuning file {}: key 'devices' must be a list", path);
  for (size_t i = 0; i < devices.size(); ++i)
    entries.push_back(from_json(devices[i], fmt::format("GEMM tuning file {}, devices[{}]", path, i)));
  return entries;
}

void check_gemm_tuning_writable(const std::string& path) {
  OutputFile probe(path, "GEMM tuning file");  // its temporary is created, then removed uncommitted
}

void write_gemm_tuning(const std::string& path, const DeviceGemmTuning& entry) {
  nlohmann::json devices = nlohmann::json::array();
  for (const auto& other : read_gemm_tuning(path))
    if (!(other.platform == entry.platform && other.device == entry.device && other.driver == entry.driver))
      devices.push_back(to_json(other));
  devices.push_back(to_json(entry));
  write_file(path, nlohmann::json{{"format", kFormat}, {"devices", devices}}.dump(2) + "\n", "GEMM tuning file");
}

std::vector<std::pair<GemmShape, size_t>> shape_counts(const std::vector<GemmShape>& sequence) {
  std::map<GemmShape, size_t> counts;
  for (const auto& shape : sequence) ++counts[shape];
  return {counts.begin(), counts.end()};
}

namespace {

// One shape's operands (packed, row-major, values in [-1, 1]) and a double-precision reference
// for a sample of C's rows (the first and last among them): the product and the bound on its
// float32 rounding error.
struct ShapeTrial {
  GemmShape shape;
  size_t count = 1;
  Tensor<float> a, b, c;
  std::vector<size_t> rows;                        // the checked rows of C
  std::vector<double> expected, rounding_bound;    // rows.size() x n

  ShapeTrial(Context& context, const GemmShape& s, size_t count_, uint64_t seed) : shape(s), count(count_) {
    const size_t a_size = s.m * s.k, b_size = s.k * s.n;
    std::mt19937_64 random(seed);
    std::uniform_real_distribution<float> uniform(-1.0f, 1.0f);
    std::vector<float> ha(a_size * s.batch), hb(b_size * s.batch);
    for (auto& v : ha) v = uniform(random);
    for (auto& v : hb) v = uniform(random);
    a = Tensor<float>::from_host(context, {ha.size()}, ha);
    b = Tensor<float>::from_host(context, {hb.size()}, hb);
    c = Tensor<float>(context, {s.m * s.n * s.batch});
    // The last product of the batch is checked (its offsets exercise the strides); as many rows as
    // keep the reference under about 2^28 multiply-adds.
    const float* pa = ha.data() + (s.batch - 1) * a_size;
    const float* pb = hb.data() + (s.batch - 1) * b_size;
    const size_t samples =
        std::clamp<size_t>(size_t(double(1 << 28) / (double(s.n) * double(s.k))), std::min<size_t>(s.m, 2), std::min<size_t>(s.m, 64));
    for (size_t i = 0; i < samples; ++i) rows.push_back(samples == 1 ? 0 : i * (s.m - 1) / (samples - 1));
    expected.assign(samples * s.n, 0.0);
    rounding_bound.assign(samples * s.n, 0.0);
    // |fl(x·y) - x·y| <= gamma_k · |x|·|y| (Higham), gamma_k = k·u / (1 - k·u), u = 2^-24; twice it,
    // as CLBlast's kernels may add partial sums in another order.
    const double u = std::ldexp(1.0, -24), gamma = 2 * double(s.k) * u / (1 - double(s.k) * u);
    for (size_t i = 0; i < samples; ++i) {
      double* e = &expected[i * s.n];
      double* bound = &rounding_bound[i * s.n];
      for (size_t p = 0; p < s.k; ++p) {
        const double x = s.trans_a ? pa[p * s.m + rows[i]] : pa[rows[i] * s.k + p];
        if (!s.trans_b)
          for (size_t j = 0; j < s.n; ++j) {
            e[j] += x * pb[p * s.n + j];
            bound[j] += std::abs(x * pb[p * s.n + j]);
          }
        else
          for (size_t j = 0; j < s.n; ++j) {
            e[j] += x * pb[j * s.k + p];
            bound[j] += std::abs(x * pb[j * s.k + p]);
          }
      }
      for (size_t j = 0; j < s.n; ++j) bound[j] *= gamma;
    }
  }

  void run() {
    const auto& s = shape;
    gemm_strided_batched(s.trans_a ? Transpose::kYes : Transpose::kNo, s.trans_b ? Transpose::kYes : Transpose::kNo,
                         s.m, s.n, s.k, 1.0f, a, s.trans_a ? s.m : s.k, s.m * s.k, b, s.trans_b ? s.k : s.n,
                         s.k * s.n, 0.0f, c, s.n, s.m * s.n, s.batch);
  }

  // "" or how the last product differs from the reference.
  std::string check() const {
    const auto& s = shape;
    const std::vector<float> values = c.download();
    const float* last = values.data() + (s.batch - 1) * s.m * s.n;
    for (size_t i = 0; i < rows.size(); ++i)
      for (size_t j = 0; j < s.n; ++j) {
        const double error = std::abs(double(last[rows[i] * s.n + j]) - expected[i * s.n + j]);
        if (!(error <= rounding_bound[i * s.n + j]))
          return fmt::format("C[{}][{}] = {} against {} (error {:.3g}, bound {:.3g})", rows[i], j,
                             last[rows[i] * s.n + j], expected[i * s.n + j], error, rounding_bound[i * s.n + j]);
      }
    return "";
  }
};

double seconds_since(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

// The class's time with `choice` (nullptr: the default): each shape run once and checked, then the
// best of three runs, weighted by how often a step runs it. Throws on an error or a wrong product.
double class_seconds(Context& context, std::vector<ShapeTrial>& trials, const GemmKernelChoice* choice) {
  GemmTrial trial(context, choice);
  double total = 0;
  for (auto& t : trials) {
    t.c.fill(std::numeric_limits<float>::quiet_NaN());  // a kernel that skips part of C shows as NaN
    t.run();
    context.finish();
    if (const std::string wrong = t.check(); !wrong.empty()) fail("wrong product: {}", wrong);
    double best = std::numeric_limits<double>::infinity();
    for (int r = 0; r < 3; ++r) {
      const auto start = std::chrono::steady_clock::now();
      t.run();
      context.finish();
      best = std::min(best, seconds_since(start));
    }
    total += best * double(t.count);
  }
  return total;
}

}  // namespace

namespace {

// One shape class under search: its products, its default time and the best set found.
struct SearchedClass {
  GemmShapeClass key;
  std::vector<ShapeTrial> trials;
  double default_seconds = 0, best_seconds = 0;
  const GemmKernelChoice* best = nullptr;
};

// Tries candidates on one class until its share of the time is spent; a set the device cannot
// build or run, or one that computes a wrong product, is rejected and said so.
void search_class(Context& context, SearchedClass& c, const std::vector<GemmKernelChoice>& candidates,
                  const GemmLimits& limits, double budget, const std::string& label, const TuneOptions& options,
                  const std::function<void(const std::string&)>& say) {
  const auto class_start = std::chrono::steady_clock::now();
  say(fmt::format("{}: default {:.2f} ms per step", label, c.default_seconds * 1e3));
  size_t tried = 0, rejected = 0;
  for (const auto& candidate : candidates) {
    if (seconds_since(class_start) >= budget || (options.max_candidates && tried >= options.max_candidates)) break;
    ++tried;
    if (const std::string problem = gemm_choice_problem(candidate, limits); !problem.empty()) {
      ++rejected;  // it might compute some shapes right and others wrong
      say(fmt::format("{}: rejected {}: {}", label, candidate.to_string(), problem));
      continue;
    }
    try {
      const double seconds = class_seconds(context, c.trials, &candidate);
      const bool better = seconds < c.best_seconds;
      if (better) {
        c.best_seconds = seconds;
        c.best = &candidate;
      }
      say(fmt::format("{}: {:.2f} ms{} {}", label, seconds * 1e3, better ? " (best so far)" : "", candidate.to_string()));
    } catch (const std::exception& error) {  // a set the device cannot build or run, or a wrong product
      ++rejected;
      say(fmt::format("{}: rejected {}: {}", label, candidate.to_string(), error.what()));
    }
  }
  say(fmt::format("{}: {} sets tried ({} rejected); best {:.2f} ms against the default's {:.2f}", label, tried,
                  rejected, c.best_seconds * 1e3, c.default_seconds * 1e3));
}

// Classes join the table, largest saving first, while the step's time (products plus the
// overrides the switches between sets need) goes down.
DeviceGemmTuning keep_classes(Context& context, const std::vector<GemmShape>& sequence,
                              const std::vector<SearchedClass>& classes, const TuneOptions& options,
                              double override_seconds, const std::function<void(const std::string&)>& say,
                              double elapsed_seconds) {
  std::map<GemmShapeClass, GemmKernelChoice> table;
  auto step_seconds = [&](const std::map<GemmShapeClass, GemmKernelChoice>& t) {
    double total = override_seconds * double(gemm_overrides_per_step(context, sequence, t));
    for (const auto& c : classes) total += t.count(c.key) ? c.best_seconds : c.default_seconds;
    return total;
  };
  std::vector<const SearchedClass*> by_saving;
  for (const auto& c : classes)
    if (c.best && c.best_seconds < options.keep_below * c.default_seconds) by_saving.push_back(&c);
  std::sort(by_saving.begin(), by_saving.end(), [](const SearchedClass* x, const SearchedClass* y) {
    return x->default_seconds - x->best_seconds > y->default_seconds - y->best_seconds;
  });
  const double untuned = step_seconds(table);
  double current = untuned;
  DeviceGemmTuning result{context.info().platform_name, context.info().name, context.info().driver_version, {}};
  for (const SearchedClass* c : by_saving) {
    auto trial = table;
    trial[c->key] = *c->best;
    const double seconds = step_seconds(trial);
    if (seconds >= current) continue;
    table = std::move(trial);
    current = seconds;
    std::vector<std::pair<GemmShape, size_t>> shapes;
    for (const auto& t : c->trials) shapes.push_back({t.shape, t.count});
    result.classes.push_back({c->key, *c->best, c->best_seconds, c->default_seconds, shapes});
  }
  say(fmt::format("kept {} of {} classes: the step's GEMMs {:.1f} ms -> {:.1f} ms (with {} overrides per step), in {:.0f} s",
                  result.classes.size(), classes.size(), untuned * 1e3, current * 1e3,
                  gemm_overrides_per_step(context, sequence, table), elapsed_seconds));
  return result;
}

}  // namespace

DeviceGemmTuning tune_gemm(Context& context, const std::vector<GemmShape>& sequence, const TuneOptions& options) {
  const std::function<void(const std::string&)> say = [&](const std::string& line) {
    if (options.progress) options.progress(line);
  };
  const auto start = std::chrono::steady_clock::now();
  std::map<GemmShapeClass, std::vector<std::pair<GemmShape, size_t>>> members;
  for (const auto& [shape, count] : shape_counts(sequence))
    if (!shape.is_double) members[shape_class(shape)].push_back({shape, count});
  const GemmLimits limits = gemm_limits(context);
  const std::vector<GemmKernelChoice> candidates =
      options.candidates.empty() ? gemm_candidates(limits, options.seed) : options.candidates;
  const double override_seconds = gemm_override_seconds(context);
  say(fmt::format("{} shape classes, {} candidate sets, {:.0f} s; switching a class's set costs {:.2f} ms per kernel",
                  members.size(), candidates.size(), options.seconds, override_seconds * 1e3));

  // Each class's default time first, so the search starts where the time goes.
  std::vector<SearchedClass> classes;
  for (const auto& [key, shapes] : members) {
    SearchedClass c{key, {}, 0, 0, nullptr};
    for (const auto& [shape, count] : shapes) c.trials.emplace_back(context, shape, count, options.seed + c.trials.size());
    c.default_seconds = c.best_seconds = class_seconds(context, c.trials, nullptr);
    classes.push_back(std::move(c));
  }
  std::sort(classes.begin(), classes.end(),
            [](const SearchedClass& x, const SearchedClass& y) { return x.default_seconds > y.default_seconds; });
  for (size_t index = 0; index < classes.size(); ++index) {
    SearchedClass& c = classes[index];
    const double budget = (options.seconds - seconds_since(start)) / double(classes.size() - index);
    const std::string label = fmt::format("[{}/{}] {} ({} shape{})", index + 1, classes.size(), c.key.to_string(),
                                          c.trials.size(), c.trials.size() == 1 ? "" : "s");
    search_class(context, c, candidates, limits, budget, label, options, say);
  }
  DeviceGemmTuning result = keep_classes(context, sequence, classes, options, override_seconds, say, seconds_since(start));
  clblast::ClearCache();  // the programs of the sets tried; the kept ones build again on first use
  return result;
}

}  // namespace magicvo
