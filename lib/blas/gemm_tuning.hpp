#pragma once
// GEMM parameters for devices CLBlast's database does not know (PoCL, NVIDIA's Hopper among others),
// found by `magicvo tune` on the shapes a configured model runs.
//
// A search tries Xgemm and XgemmDirect parameter sets through clblast::OverrideParameters, one shape
// class at a time, checks every product against a double-precision host reference, and keeps the
// fastest correct set per class when it beats the device's default. The result goes to a file keyed
// by platform, device name and driver version; the first CLBlast GEMM of a later run on that
// device loads it (gemm.hpp: GemmTuning::kTuned), and every float32 product then runs its class's
// set. Products of classes without an entry, and float64 ones, keep the default.
//
// The file: $MAGICVO_GEMM_TUNING_FILE, else $XDG_CACHE_HOME/magicvo/gemm-tuning.json, else
// ~/.cache/magicvo/gemm-tuning.json. Different parameters sum in a different order, so a tuned
// device gives results that differ in the last bits from an untuned one; with the same file, runs
// repeat bit for bit as before.
#include <cstddef>
#include <cstdint>
#include <functional>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "runtime/context.hpp"

namespace magicvo {

// One product as gemm_strided_batched sees it (float32 or float64).
struct GemmShape {
  bool trans_a = false, trans_b = false;
  size_t m = 0, n = 0, k = 0, batch = 1;
  bool is_double = false;
  bool operator<(const GemmShape& o) const;
  bool operator==(const GemmShape& o) const { return !(*this < o) && !(o < *this); }
};

// Products that share a parameter set: the same transposes, batched or not, and m, n, k in the
// same power-of-two bracket (m_log2 = ceil(log2 m)).
struct GemmShapeClass {
  bool trans_a = false, trans_b = false, batched = false;
  int m_log2 = 0, n_log2 = 0, k_log2 = 0;
  bool operator<(const GemmShapeClass& o) const;
  bool operator==(const GemmShapeClass& o) const { return !(*this < o) && !(o < *this); }
  std::string to_string() const;  // "NT m<=16 n<=4096 k<=512"
};
GemmShapeClass shape_class(const GemmShape& shape);

// A kernel ("Xgemm", the indirect kernel with its padding and transposing helpers, or
// "XgemmDirect") with every one of its parameters.
struct GemmKernelChoice {
  std::string kernel;
  std::map<std::string, size_t> parameters;
  bool operator==(const GemmKernelChoice& o) const { return kernel == o.kernel && parameters == o.parameters; }
  bool operator!=(const GemmKernelChoice& o) const { return !(*this == o); }
  std::string to_string() const;  // "Xgemm MWG=64 NWG=64 ..."
};

// The device limits a parameter set must respect.
struct GemmLimits {
  size_t max_work_group_size = 0;
  size_t local_memory_bytes = 0;
  // The work-group the indirect kernel's helpers (Copy, Pad, Transpose, Padtranspose) run with,
  // from CLBlast's database: a device with smaller groups cannot run the indirect kernel at all.
  size_t indirect_helper_work_group = 0;
};
GemmLimits gemm_limits(Context& context);

// "" when `choice` is a complete set that CLBlast's kernels accept on a device with `limits`
// (CLBlast's tuner constraints), else what is wrong, naming the parameter.
std::string gemm_choice_problem(const GemmKernelChoice& choice, const GemmLimits& limits);

// Every valid set of the search space, Xgemm and XgemmDirect interleaved, in an order shuffled
// by `seed` (the same seed, the same order).
std::vector<GemmKernelChoice> gemm_candidates(const GemmLimits& limits, uint64_t seed);

struct TunedGemmClass {
  GemmShapeClass shape_class;
  GemmKernelChoice choice;
  double tuned_seconds = 0, default_seconds = 0;  // one step's products of the class
  std::vector<std::pair<GemmShape, size_t>> shapes;  // with how often one step runs each
};

struct DeviceGemmTuning {
  std::string platform, device, driver;
  std::vector<TunedGemmClass> classes;
  bool matches(const DeviceEntry& entry) const;
};

std::string gemm_tuning_file();
// Every device's entry in `path` (none when the file does not exist), validated: a mistake throws
// an Error naming the file, the device entry and the key.
std::vector<DeviceGemmTuning> read_gemm_tuning(const std::string& path);
// Replaces (or adds) `entry`'s device in `path`, keeping the other devices; written to a temporary
// file and renamed, so the file is never half-written.
void write_gemm_tuning(const std::string& path, const DeviceGemmTuning& entry);
// Throws, naming the file, unless write_gemm_tuning could write `path` (checked before a search).
void check_gemm_tuning_writable(const std::string& path);
// Rereads the tuning file for `context`'s device (the next GEMM applies what it holds).
void reload_gemm_tuning(Context& context);

// Records the shape of every CLBlast GEMM run while it lives (one recording at a time).
class GemmShapeRecording {
 public:
  GemmShapeRecording();
  ~GemmShapeRecording();
  GemmShapeRecording(const GemmShapeRecording&) = delete;
  GemmShapeRecording& operator=(const GemmShapeRecording&) = delete;
  // Every product in the order it ran.
  const std::vector<GemmShape>& sequence() const { return sequence_; }
  void add(const GemmShape& shape) { sequence_.push_back(shape); }

 private:
  std::vector<GemmShape> sequence_;
};

// Each distinct shape of `sequence` with how many times it occurs.
std::vector<std::pair<GemmShape, size_t>> shape_counts(const std::vector<GemmShape>& sequence);

// Switching a class's set costs a clblast::OverrideParameters per kernel whose parameters change
// (about 0.9 ms on PoCL: CLBlast rebuilds its database entry). These let the search count it:
// the overrides a step of `sequence` needs with `table`, in the steady state of step after step,
// and the seconds one override takes on the device.
size_t gemm_overrides_per_step(Context& context, const std::vector<GemmShape>& sequence,
                               const std::map<GemmShapeClass, GemmKernelChoice>& table);
double gemm_override_seconds(Context& context);

// While it lives, every float32 CLBlast GEMM on the device runs `choice` (nullptr: the device's
// default set). Used by the search; restores the previous tuning when it ends.
class GemmTrial {
 public:
  GemmTrial(Context& context, const GemmKernelChoice* choice);
  ~GemmTrial();
  GemmTrial(const GemmTrial&) = delete;
  GemmTrial& operator=(const GemmTrial&) = delete;

 private:
  Context& context_;
};

struct TuneOptions {
  double seconds = 300;          // the whole search, split evenly over the classes
  size_t max_candidates = 0;     // per class; 0: as many as the time allows
  uint64_t seed = 1;
  double keep_below = 0.97;      // a set is kept when it takes less than this share of the default's time
  // The sets to try, in order. One that breaks a rule of gemm_choice_problem, that CLBlast cannot
  // build or run, or whose products are wrong, is rejected. Empty: gemm_candidates(limits, seed).
  std::vector<GemmKernelChoice> candidates;
  std::function<void(const std::string&)> progress;  // one line per tried set
};

// Searches each float32 class of `sequence` (the products of one step, in order) on `context`'s
// device, then keeps the classes whose tuned sets save more than the switches between them cost.
DeviceGemmTuning tune_gemm(Context& context, const std::vector<GemmShape>& sequence, const TuneOptions& options);

}  // namespace magicvo
