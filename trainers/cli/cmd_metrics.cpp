// `magicvo metrics`: KITTI odometry errors of any two KITTI-format pose files.
#include <fmt/format.h>

#include "datasets/kitti.hpp"
#include "metrics/kitti_metrics.hpp"
#include "trainers/cli/commands.hpp"

namespace magicvo::cli {

void add_metrics_command(CLI::App& app) {
  auto* command = app.add_subcommand("metrics", "KITTI odometry errors (t_rel, r_rel, ATE) of an estimate against ground truth");
  struct Options {
    std::string gt, est, align = "none";
    bool json = false;
  };
  auto o = std::make_shared<Options>();
  command->add_option("--gt", o->gt, "ground-truth poses (KITTI format: 12 numbers a line)")->required();
  command->add_option("--est", o->est, "estimated poses, one per ground-truth frame")->required();
  command->add_option("--align", o->align, "alignment for ATE: " + enum_choices<Alignment>());
  command->add_flag("--json", o->json, "print one JSON object");
  command->callback([o] {
    const auto gt = read_poses_file(o->gt);
    const auto est = read_poses_file(o->est);
    const OdometryErrors e = evaluate_odometry(gt, est, parse_enum<Alignment>(o->align, "--align"));
    if (o->json) {
      fmt::print("{}\n", errors_json(e));
      return;
    }
    fmt::print("frames {}, segments {}\n", e.frames, e.segments);
    fmt::print("t_rel {} %   r_rel {} deg/100 m   ATE {:.3f} m (alignment {}){}\n", format_rate(e.t_rel_percent, e.segments, 3),
               format_rate(e.r_rel_deg_per_100m, e.segments, 3), e.ate_m, name_of(e.alignment),
               e.segments ? "" : "\n(the trajectory is shorter than 100 m: no KITTI segment, so no t_rel or r_rel)");
    fmt::print("per frame: {:.4f} m, {:.4f} deg\n", e.frame_t_error_m, e.frame_r_error_deg);
    fmt::print("{:>8} {:>10} {:>16} {:>9}\n", "length", "t (%)", "r (deg/100 m)", "segments");
    for (const auto& p : e.per_length)
      fmt::print("{:>8.0f} {:>10.3f} {:>16.3f} {:>9}\n", p.length, p.t_percent, p.r_deg_per_100m, p.segments);
  });
}

}  // namespace magicvo::cli
