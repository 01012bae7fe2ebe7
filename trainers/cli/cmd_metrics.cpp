// `magicvo metrics`: KITTI odometry errors of an estimate against ground truth, one pair of KITTI
// pose files or two folders of them (XX.txt, as eval writes them and the devkit reads them).
#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include <filesystem>

#include "core/error.hpp"
#include "datasets/kitti.hpp"
#include "metrics/kitti_metrics.hpp"
#include "trainers/cli/commands.hpp"

namespace magicvo::cli {

namespace fs = std::filesystem;

namespace {

void print_errors(const OdometryErrors& e) {
  fmt::print("frames {}, segments {}, alignment {}{}\n", e.frames, e.segments, name_of(e.alignment),
             e.alignment == Alignment::kNone || e.alignment == Alignment::kRigid ? ""
                                                                                   : fmt::format(" (scale {:.6g})", e.scale));
  fmt::print("t_rel {} %   r_rel {} deg/100 m   ATE {:.3f} m{}\n", format_rate(e.t_rel_percent, e.segments, 3),
             format_rate(e.r_rel_deg_per_100m, e.segments, 3), e.ate_m,
             e.segments ? "" : "\n(the trajectory is shorter than 100 m: no KITTI segment, so no t_rel or r_rel)");
  fmt::print("per frame (RPE): {:.4f} m, {:.4f} deg\n", e.frame_t_error_m, e.frame_r_error_deg);
  fmt::print("{:>8} {:>10} {:>16} {:>9}\n", "length", "t (%)", "r (deg/100 m)", "segments");
  for (const auto& p : e.per_length)
    fmt::print("{:>8.0f} {:>10.3f} {:>16.3f} {:>9}\n", p.length, p.t_percent, p.r_deg_per_100m, p.segments);
}

// The sequences two folders have in common, or those asked for (each must be in both).
std::vector<std::string> sequences_to_score(const std::string& gt, const std::string& est, const std::string& asked) {
  if (!asked.empty()) return parse_sequence_list(asked);
  std::vector<std::string> ids;
  for (const auto& entry : fs::directory_iterator(est))
    if (entry.path().extension() == ".txt" && fs::exists(fs::path(gt) / entry.path().filename()))
      ids.push_back(entry.path().stem().string());
  std::sort(ids.begin(), ids.end());
  if (ids.empty())
    fail("metrics: no XX.txt in --est {} has a ground truth of the same name in --gt {}", est, gt);
  return ids;
}

void score_folders(const std::string& gt, const std::string& est, const std::string& asked, Alignment alignment,
                   bool json) {
  const std::vector<std::string> ids = sequences_to_score(gt, est, asked);
  std::vector<OdometryErrors> errors;
  for (const auto& id : ids) {
    check_sequence_id(id);
    const std::string gt_file = (fs::path(gt) / (id + ".txt")).string(), est_file = (fs::path(est) / (id + ".txt")).string();
    try {
      errors.push_back(evaluate_odometry(read_poses_file(gt_file), read_poses_file(est_file), alignment));
    } catch (const Error& error) {
      fail("metrics: sequence {} ({} against {}): {}", id, est_file, gt_file, error.what());
    }
  }
  const OdometryErrors all = combine(errors), by_sequence = mean_of_sequences(errors);
  if (json) {
    nlohmann::json sequences = nlohmann::json::array();
    for (size_t i = 0; i < ids.size(); ++i) {
      nlohmann::json entry = nlohmann::json::parse(errors_json(errors[i]));
      entry["sequence"] = ids[i];
      sequences.push_back(entry);
    }
    fmt::print("{}\n", nlohmann::json{{"alignment", name_of(alignment)},
                                      {"sequences", sequences},
                                      {"mean", nlohmann::json::parse(errors_json(all))},
                                      {"mean_of_sequences", nlohmann::json::parse(errors_json(by_sequence))}}
                           .dump());
    return;
  }
  fmt::print("alignment {}\n", name_of(alignment));
  fmt::print("{:<22} {:>9} {:>13} {:>9} {:>9} {:>9} {:>9} {:>9}\n", "Seq.", "t_rel(%)", "r_rel(°/100m)", "ATE(m)",
             "RPE(m)", "RPE(°)", "scale", "segments");
  auto row = [](const std::string& name, const OdometryErrors& e) {
    fmt::print("{:<22} {:>9} {:>13} {:>9.3f} {:>9.4f} {:>9.4f} {:>9} {:>9}\n", name,
               format_rate(e.t_rel_percent, e.segments, 3), format_rate(e.r_rel_deg_per_100m, e.segments, 3), e.ate_m,
               e.frame_t_error_m, e.frame_r_error_deg, std::isfinite(e.scale) ? fmt::format("{:.4f}", e.scale) : "",
               e.segments);
  };
  for (size_t i = 0; i < ids.size(); ++i) row(ids[i], errors[i]);
  row("mean, all segments", all);
  row("mean of the sequences", by_sequence);
  fmt::print("(\"all segments\" is the devkit's: every segment of every sequence weighs the same, so a long sequence "
             "weighs more; \"of the sequences\" weighs each sequence the same)\n");
}

}  // namespace

void add_metrics_command(CLI::App& app) {
  auto* command = app.add_subcommand(
      "metrics", "KITTI odometry errors (t_rel, r_rel, ATE, RPE) of an estimate against ground truth, or of folders of them");
  struct Options {
    std::string gt, est, sequences, align = "none";
    bool json = false;
  };
  auto o = std::make_shared<Options>();
  command->add_option("--gt", o->gt, "ground-truth poses (KITTI format: 12 numbers a line), or a folder of XX.txt")
      ->required();
  command->add_option("--est", o->est, "estimated poses, one per ground-truth frame, or a folder of XX.txt")->required();
  command->add_option("--sequences", o->sequences,
                      "folders: the sequences to score (default: every XX.txt of --est with a ground truth)");
  command->add_option("--align", o->align,
                      "how the estimate is fitted to the ground truth before every figure: " + enum_choices<Alignment>() +
                          " (kitti-odom-eval's; 6dof and 7dof are evo's --align and --align --correct_scale)");
  command->add_flag("--json", o->json, "print one JSON object");
  command->callback([o] {
    const Alignment alignment = parse_enum<Alignment>(o->align, "--align");
    const bool gt_folder = fs::is_directory(o->gt), est_folder = fs::is_directory(o->est);
    if (gt_folder != est_folder)
      fail("metrics: --gt {} is {} and --est {} is {}: give two files or two folders", o->gt,
           gt_folder ? "a folder" : "a file", o->est, est_folder ? "a folder" : "a file");
    if (gt_folder) return score_folders(o->gt, o->est, o->sequences, alignment, o->json);
    if (!o->sequences.empty()) fail("metrics: --sequences is for folders; --gt and --est are files");
    const OdometryErrors e = evaluate_odometry(read_poses_file(o->gt), read_poses_file(o->est), alignment);
    if (o->json) {
      fmt::print("{}\n", errors_json(e));
      return;
    }
    print_errors(e);
  });
}

}  // namespace magicvo::cli
