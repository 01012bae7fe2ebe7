#include "trainers/plot.hpp"

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>
#include <filesystem>

#include <fmt/format.h>

#include "core/error.hpp"
#include "io/output_file.hpp"

namespace magicvo {

namespace {

// "Nice" tick positions covering [low, high].
std::vector<double> ticks(double low, double high, int wanted) {
  const double span = high - low;
  const double raw = span / std::max(wanted, 1);
  const double magnitude = std::pow(10.0, std::floor(std::log10(raw)));
  double step = magnitude;
  for (double m : {1.0, 2.0, 5.0, 10.0})
    if (m * magnitude >= raw) {
      step = m * magnitude;
      break;
    }
  std::vector<double> out;
  for (double t = std::ceil(low / step) * step; t <= high + 1e-9 * span; t += step) out.push_back(t);
  return out;
}

std::string label(double value) {
  if (std::abs(value) >= 1000 || (std::abs(value) < 0.01 && value != 0)) return fmt::format("{:.1e}", value);
  return fmt::format("{:g}", std::round(value * 1000) / 1000);
}

}  // namespace

void write_plot(const std::string& path, const std::vector<Series>& series, const PlotOptions& o) {
  cv::Mat image(o.height, o.width, CV_8UC3, cv::Scalar(255, 255, 255));
  const int left = 90, right = 30, top = 50, bottom = 70;
  const int plot_w = o.width - left - right, plot_h = o.height - top - bottom;
  auto transform_y = [&](double y) { return o.log_y ? std::log10(std::max(y, 1e-12)) : y; };
  double x0 = INFINITY, x1 = -INFINITY, y0 = INFINITY, y1 = -INFINITY;
  for (const auto& s : series)
    for (size_t i = 0; i < s.x.size(); ++i) {
      if (!std::isfinite(s.x[i]) || !std::isfinite(s.y[i])) continue;
      x0 = std::min(x0, s.x[i]), x1 = std::max(x1, s.x[i]);
      y0 = std::min(y0, transform_y(s.y[i])), y1 = std::max(y1, transform_y(s.y[i]));
    }
  if (!std::isfinite(x0)) x0 = 0, x1 = 1, y0 = 0, y1 = 1;
  if (x1 - x0 < 1e-9) x0 -= 0.5, x1 += 0.5;
  if (y1 - y0 < 1e-9) y0 -= 0.5, y1 += 0.5;
  const double pad_x = 0.04 * (x1 - x0), pad_y = 0.06 * (y1 - y0);
  x0 -= pad_x, x1 += pad_x, y0 -= pad_y, y1 += pad_y;
  if (o.equal_axes) {  // widen the narrower range so a metre spans the same pixels both ways
    const double scale = std::max((x1 - x0) / plot_w, (y1 - y0) / plot_h);
    const double cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
    x0 = cx - scale * plot_w / 2, x1 = cx + scale * plot_w / 2;
    y0 = cy - scale * plot_h / 2, y1 = cy + scale * plot_h / 2;
  }
  auto px = [&](double x) { return int(std::lround(left + (x - x0) / (x1 - x0) * plot_w)); };
  auto py = [&](double y) { return int(std::lround(top + plot_h - (transform_y(y) - y0) / (y1 - y0) * plot_h)); };
  auto py_raw = [&](double t) { return int(std::lround(top + plot_h - (t - y0) / (y1 - y0) * plot_h)); };
  const cv::Scalar grid(225, 225, 225), ink(40, 40, 40);
  const int font = cv::FONT_HERSHEY_SIMPLEX;
  for (double t : ticks(x0, x1, 8)) {
    cv::line(image, {px(t), top}, {px(t), top + plot_h}, grid, 1);
    cv::putText(image, label(t), {px(t) - 18, top + plot_h + 22}, font, 0.45, ink, 1, cv::LINE_AA);
  }
  for (double t : ticks(y0, y1, 7)) {
    cv::line(image, {left, py_raw(t)}, {left + plot_w, py_raw(t)}, grid, 1);
    cv::putText(image, label(o.log_y ? std::pow(10.0, t) : t), {8, py_raw(t) + 5}, font, 0.45, ink, 1, cv::LINE_AA);
  }
  cv::rectangle(image, {left, top}, {left + plot_w, top + plot_h}, ink, 1);
  int baseline = 0;
  const cv::Size title_size = cv::getTextSize(o.title, font, 0.65, 1, &baseline);
  cv::putText(image, o.title, {left + (plot_w - title_size.width) / 2, 28}, font, 0.65, ink, 1, cv::LINE_AA);
  cv::putText(image, o.x_label, {left + plot_w / 2 - 40, o.height - 20}, font, 0.5, ink, 1, cv::LINE_AA);
  cv::putText(image, o.y_label, {8, top - 10}, font, 0.5, ink, 1, cv::LINE_AA);
  int legend_y = top + 20;
  for (const auto& s : series) {
    const cv::Scalar colour(s.colour[0], s.colour[1], s.colour[2]);
    std::vector<cv::Point> points;
    for (size_t i = 0; i < s.x.size(); ++i)
      if (std::isfinite(s.x[i]) && std::isfinite(s.y[i])) points.emplace_back(px(s.x[i]), py(s.y[i]));
    if (points.size() > 1) cv::polylines(image, points, false, colour, 2, cv::LINE_AA);
    if (s.markers)
      for (const auto& p : points) cv::circle(image, p, 4, colour, cv::FILLED, cv::LINE_AA);
    if (o.mark_start && !points.empty()) cv::circle(image, points.front(), 7, colour, 2, cv::LINE_AA);
    cv::line(image, {left + plot_w - 280, legend_y - 5}, {left + plot_w - 250, legend_y - 5}, colour, 3);
    cv::putText(image, s.name, {left + plot_w - 242, legend_y}, font, 0.5, ink, 1, cv::LINE_AA);
    legend_y += 22;
  }
  if (o.mark_start) cv::putText(image, "o = start", {left + plot_w - 242, legend_y}, font, 0.45, ink, 1, cv::LINE_AA);
  write_image(path, image, "plot");
}

}  // namespace magicvo
