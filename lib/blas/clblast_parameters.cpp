// CLBlast's GEMM parameters per device: the database's, the set pinned for PoCL on x86, and the
// tuned sets of `magicvo tune` per shape class, switched before each product (select_for). CLBlast
// keeps its parameters per device for the whole process (OverrideParameters), so this state is kept
// per device too, behind one lock: two contexts on one device share what CLBlast has in force.
#include <clblast.h>

#include <map>
#include <mutex>
#include <optional>
#include <string>
#include <unordered_map>
#include <vector>

#include "blas/gemm.hpp"
#include "blas/gemm_backends.hpp"
#include "blas/gemm_tuning.hpp"
#include "core/error.hpp"
#include "core/runtime_options.hpp"

namespace magicvo {

namespace {

bool is_pocl_cpu(const DeviceEntry& device) {
  return device.is_cpu && device.platform_name.find("Portable Computing Language") != std::string::npos;
}

bool defaults_requested() { return runtime_options().gemm_defaults; }

// Hand-picked Xgemm parameters for PoCL on x86 CPUs (`magicvo bench gemm` prints them against the
// database's fallback, side by side; about 4-5x on the encoder's shapes on two cores).
const std::unordered_map<std::string, size_t> kPoclXgemm = {
    {"GEMMK", 0}, {"KREG", 1}, {"KWG", 32}, {"KWI", 2},  {"MDIMA", 8}, {"MDIMC", 8}, {"MWG", 64}, {"NDIMB", 8},
    {"NDIMC", 8}, {"NWG", 64}, {"SA", 1},   {"SB", 1},   {"STRM", 0},  {"STRN", 0},  {"VWM", 8},  {"VWN", 8}};

// The kernels whose parameters a GEMM depends on: the indirect kernel, the direct one, and the
// routine's switch between them (XGEMM_MIN_INDIRECT_SIZE: products below its cube run direct).
const char* const kGemmKernels[] = {"Xgemm", "XgemmDirect", "GemmRoutine"};
// Indirect always (0) or direct always (its cube, 2^63, exceeds any product's m·n·k).
constexpr size_t kAlwaysIndirect = 0, kAlwaysDirect = size_t(1) << 21;

using Parameters = std::unordered_map<std::string, size_t>;

// What float32 products run: the two kernels' parameters and the routine's switch between them.
struct GemmState {
  Parameters xgemm, direct;
  size_t min_indirect = 0;
  bool operator==(const GemmState& o) const {
    return xgemm == o.xgemm && direct == o.direct && min_indirect == o.min_indirect;
  }
};

// CLBlast's rule (Xgemm::UseDirectKernel): direct when m·n·k is below the cube of the threshold.
bool runs_direct(const GemmShape& shape, size_t min_indirect) {
  const auto cube = static_cast<unsigned long long>(min_indirect) * min_indirect * min_indirect;
  return static_cast<unsigned long long>(shape.m) * shape.n * shape.k < cube;
}

// Brings `state` to what a product of `shape` needs to run `choice` (nullopt: the default
// kernel for the shape, with its default parameters), changing as little as it can: each change
// is a clblast::OverrideParameters, about a millisecond on PoCL. Returns the kernels changed.
std::vector<const char*> steer(GemmState& state, const GemmState& defaults, const GemmShape& shape,
                               const std::optional<GemmKernelChoice>& choice) {
  std::vector<const char*> changed;
  const bool direct = choice ? choice->kernel == "XgemmDirect" : runs_direct(shape, defaults.min_indirect);
  const Parameters wanted = choice ? Parameters(choice->parameters.begin(), choice->parameters.end())
                                   : (direct ? defaults.direct : defaults.xgemm);
  Parameters& slot = direct ? state.direct : state.xgemm;
  if (slot != wanted) {
    slot = wanted;
    changed.push_back(direct ? "XgemmDirect" : "Xgemm");
  }
  if (runs_direct(shape, state.min_indirect) != direct) {
    state.min_indirect = !choice ? defaults.min_indirect : direct ? kAlwaysDirect : kAlwaysIndirect;
    changed.push_back("GemmRoutine");
  }
  return changed;
}

struct DeviceTuning {
  GemmTuning tuning = GemmTuning::kDatabase;
  // The database's parameters per precision and kernel, read before the first override so they can be restored.
  std::map<std::pair<int, std::string>, Parameters> database;
  // From the tuning file (float32 only); the float32 state without tuning, and the one in force.
  std::map<GemmShapeClass, GemmKernelChoice> tuned;
  GemmState defaults, current;
  bool trial = false;  // a GemmTrial holds the device: per-call selection is off
};

std::mutex tuning_mutex;
std::map<cl_device_id, DeviceTuning> tunings;
GemmShapeRecording* recording = nullptr;  // under tuning_mutex

std::vector<clblast::Precision> precisions_of(Context& context) {
  if (context.has_fp64()) return {clblast::Precision::kSingle, clblast::Precision::kDouble};
  return {clblast::Precision::kSingle};
}

void check_status(clblast::StatusCode status, const char* call, const std::string& kernel, Context& context) {
  if (status != clblast::StatusCode::kSuccess)
    fail("CLBlast {}({}) on '{}' failed: {}", call, kernel, context.info().name,
         clblast_status_name(static_cast<int>(status)));
}

void override_kernel(Context& context, clblast::Precision precision, const std::string& kernel, const Parameters& values) {
  check_status(clblast::OverrideParameters(context.device()(), kernel, precision, values), "OverrideParameters", kernel,
               context);
}

// The parameters a precision's GEMMs use by default: the pinned Xgemm set in kPinned mode (and in
// kTuned mode, for classes without an entry, on the devices that pin), else the database's.
Parameters default_parameters(const DeviceTuning& state, clblast::Precision precision, const std::string& kernel,
                              bool pinned) {
  if (pinned && kernel == "Xgemm") return kPoclXgemm;
  return state.database.at({static_cast<int>(precision), kernel});
}

bool pins_by_default(Context& context) { return !defaults_requested() && is_pocl_cpu(context.info()); }

// Hands the float32 state's `kernel` to CLBlast.
void override_single(Context& context, DeviceTuning& state, const std::string& kernel) {
  const auto single = clblast::Precision::kSingle;
  if (kernel == "Xgemm") return override_kernel(context, single, kernel, state.current.xgemm);
  if (kernel == "XgemmDirect") return override_kernel(context, single, kernel, state.current.direct);
  Parameters routine = state.database.at({static_cast<int>(single), "GemmRoutine"});
  routine["XGEMM_MIN_INDIRECT_SIZE"] = state.current.min_indirect;
  override_kernel(context, single, kernel, routine);
}

void apply(Context& context, DeviceTuning& state, GemmTuning tuning) {
  const bool pinned = tuning == GemmTuning::kPinned || (tuning == GemmTuning::kTuned && pins_by_default(context));
  for (auto precision : precisions_of(context))
    for (const std::string kernel : kGemmKernels)
      override_kernel(context, precision, kernel, default_parameters(state, precision, kernel, pinned));
  const auto single = static_cast<int>(clblast::Precision::kSingle);
  state.defaults = {default_parameters(state, clblast::Precision::kSingle, "Xgemm", pinned),
                    state.database.at({single, "XgemmDirect"}),
                    state.database.at({single, "GemmRoutine"}).at("XGEMM_MIN_INDIRECT_SIZE")};
  state.current = state.defaults;
  state.tuning = tuning;
}

// The tuning file's entry for the device, if any (a broken file throws, naming it).
std::map<GemmShapeClass, GemmKernelChoice> tuned_classes(Context& context) {
  std::map<GemmShapeClass, GemmKernelChoice> classes;
  if (defaults_requested()) return classes;
  for (const auto& entry : read_gemm_tuning(gemm_tuning_file()))
    if (entry.matches(context.info()))
      for (const auto& tuned : entry.classes) classes[tuned.shape_class] = tuned.choice;
  return classes;
}

// The device's tuning state, set up on first use with the rule in gemm.hpp.
DeviceTuning& tuning_state(Context& context) {
  const cl_device_id id = context.device()();
  auto found = tunings.find(id);
  if (found != tunings.end()) return found->second;
  DeviceTuning state;
  for (auto precision : precisions_of(context))
    for (const std::string kernel : kGemmKernels) {
      auto& parameters = state.database[{static_cast<int>(precision), kernel}];
      check_status(clblast::RetrieveParameters(id, kernel, precision, parameters), "RetrieveParameters", kernel,
                   context);
    }
  state.tuned = tuned_classes(context);
  DeviceTuning& stored = tunings.emplace(id, std::move(state)).first->second;
  apply(context, stored, !stored.tuned.empty() ? GemmTuning::kTuned : default_gemm_tuning(context));
  return stored;
}

std::optional<GemmKernelChoice> choice_for(const std::map<GemmShapeClass, GemmKernelChoice>& table,
                                           const GemmShape& shape) {
  const auto found = table.find(shape_class(shape));
  if (found == table.end()) return std::nullopt;
  return found->second;
}

}  // namespace

namespace blas_detail {

// Before a CLBlast GEMM: recorded if a recording runs; in kTuned mode, a float32 product gets its
// class's set (or the default) if that is not the one in force.
void select_for(Context& context, const GemmShape& shape) {
  std::lock_guard<std::mutex> lock(tuning_mutex);
  if (recording) recording->add(shape);
  DeviceTuning& state = tuning_state(context);
  if (state.tuning != GemmTuning::kTuned || state.trial || shape.is_double) return;
  for (const char* kernel : steer(state.current, state.defaults, shape, choice_for(state.tuned, shape)))
    override_single(context, state, kernel);
}

}  // namespace blas_detail

void set_gemm_tuning(Context& context, GemmTuning tuning) {
  std::lock_guard<std::mutex> lock(tuning_mutex);
  DeviceTuning& state = tuning_state(context);
  if (tuning == GemmTuning::kTuned && state.tuned.empty())
    fail("no tuned GEMM parameters for '{}' in {} (`magicvo tune` finds them)", context.info().name, gemm_tuning_file());
  if (state.tuning != tuning || !(state.current == state.defaults)) apply(context, state, tuning);
}

GemmTuning gemm_tuning(Context& context) {
  std::lock_guard<std::mutex> lock(tuning_mutex);
  return tuning_state(context).tuning;
}

GemmTuning default_gemm_tuning(Context& context) {
  return pins_by_default(context) ? GemmTuning::kPinned : GemmTuning::kDatabase;
}

std::string gemm_tuning_name(GemmTuning tuning) {
  switch (tuning) {
    case GemmTuning::kPinned: return "pinned PoCL-CPU parameters";
    case GemmTuning::kTuned: return "tuned parameters (" + gemm_tuning_file() + ")";
    case GemmTuning::kDatabase: break;
  }
  return "CLBlast database";
}

void reload_gemm_tuning(Context& context) {
  std::lock_guard<std::mutex> lock(tuning_mutex);
  DeviceTuning& state = tuning_state(context);
  state.tuned = tuned_classes(context);
  apply(context, state, !state.tuned.empty() ? GemmTuning::kTuned : default_gemm_tuning(context));
}

GemmTrial::GemmTrial(Context& context, const GemmKernelChoice* choice) : context_(context) {
  std::lock_guard<std::mutex> lock(tuning_mutex);
  DeviceTuning& state = tuning_state(context);
  if (state.trial) fail("GemmTrial on '{}': a trial is already running", context.info().name);
  state.current = state.defaults;
  if (choice && choice->kernel == "Xgemm") state.current.xgemm = Parameters(choice->parameters.begin(), choice->parameters.end());
  if (choice && choice->kernel == "XgemmDirect") state.current.direct = Parameters(choice->parameters.begin(), choice->parameters.end());
  if (choice) state.current.min_indirect = choice->kernel == "Xgemm" ? kAlwaysIndirect : kAlwaysDirect;
  for (const std::string kernel : kGemmKernels) override_single(context, state, kernel);
  state.trial = true;
}

GemmTrial::~GemmTrial() {
  std::lock_guard<std::mutex> lock(tuning_mutex);
  DeviceTuning& state = tunings.at(context_.device()());
  state.trial = false;
  try {
    apply(context_, state, state.tuning);
  } catch (const std::exception&) {  // a destructor must not throw; the next GEMM's override reports it
  }
}

size_t gemm_overrides_per_step(Context& context, const std::vector<GemmShape>& sequence,
                               const std::map<GemmShapeClass, GemmKernelChoice>& table) {
  std::lock_guard<std::mutex> lock(tuning_mutex);
  const DeviceTuning& state = tuning_state(context);
  GemmState current = state.defaults;
  size_t overrides = 0;
  for (int pass = 0; pass < 2; ++pass)  // the second pass is the steady state of step after step
    for (const auto& shape : sequence)
      if (!shape.is_double) {
        const size_t changed = steer(current, state.defaults, shape, choice_for(table, shape)).size();
        if (pass == 1) overrides += changed;
      }
  return overrides;
}

double gemm_override_seconds(Context& context) {
  std::lock_guard<std::mutex> lock(tuning_mutex);
  DeviceTuning& state = tuning_state(context);
  std::vector<double> times;
  for (int i = 0; i < 5; ++i) {
    const auto start = std::chrono::steady_clock::now();
    override_single(context, state, "Xgemm");
    times.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
  }
  std::sort(times.begin(), times.end());
  return times[times.size() / 2];
}

GemmShapeRecording::GemmShapeRecording() {
  std::lock_guard<std::mutex> lock(tuning_mutex);
  if (recording) fail("GemmShapeRecording: a recording is already running");
  recording = this;
}

GemmShapeRecording::~GemmShapeRecording() {
  std::lock_guard<std::mutex> lock(tuning_mutex);
  recording = nullptr;
}

}  // namespace magicvo
