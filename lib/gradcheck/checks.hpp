#pragma once
// The gradient checks `magicvo gradcheck` runs: every kernel's backward pass against central
// finite differences, on small problems, in double precision where the device has cl_khr_fp64
// (float with looser tolerances elsewhere).
#include <functional>
#include <string>
#include <vector>

#include "gradcheck/gradcheck.hpp"
#include "runtime/context.hpp"

namespace magicvo {

struct GradCheckCase {
  std::string layer;        // what --layer selects: "conv", "bias_leaky_relu", "encoder", ...
  std::string description;  // the problem: "7x7/2 pad 3, 3->4 channels, 2x3x11x13"
  std::function<std::vector<GradCheckRow>(Context&, bool use_double)> run;
};

const std::vector<GradCheckCase>& gradient_check_cases();

// The names --layer accepts.
std::vector<std::string> gradient_check_layers();

struct GradCheckReport {
  std::vector<std::pair<const GradCheckCase*, GradCheckRow>> rows;
  bool use_double = false;
  bool fp64_missing = false;  // double was not asked away (--float): the device lacks cl_khr_fp64
  bool passed() const;
  // "" when every row passed and at least one was conclusive; else what went wrong, with the
  // failed rows named: `magicvo gradcheck` exits non-zero with it.
  std::string failure() const;
};

// Runs the cases of `layer` (empty: all) on the context, in double where the device has
// cl_khr_fp64 unless `force_float`; throws when `layer` names no case.
GradCheckReport run_gradient_checks(Context& context, const std::string& layer, bool force_float = false);
std::string format_gradient_report(const GradCheckReport& report);

}  // namespace magicvo
