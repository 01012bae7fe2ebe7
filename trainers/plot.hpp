#pragma once
// Line plots written as PNG with OpenCV's drawing functions: loss curves, x-z trajectories (equal
// axes, start marked), errors against segment length.
#include <array>
#include <string>
#include <vector>

namespace magicvo {

struct Series {
  std::string name;
  std::vector<double> x, y;
  std::array<int, 3> colour{200, 60, 40};  // BGR
  bool markers = false;
};

struct PlotOptions {
  std::string title, x_label, y_label;
  bool equal_axes = false;   // one metre is as long on both axes (trajectories)
  bool log_y = false;        // loss curves
  bool mark_start = false;   // a circle at each series' first point
  int width = 900, height = 640;
};

// Writes the plot to `path` (a temporary name, then renamed, so a reader never sees half a PNG).
void write_plot(const std::string& path, const std::vector<Series>& series, const PlotOptions& options);

}  // namespace magicvo
