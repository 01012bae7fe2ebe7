// magicvo._core: the library's calls for the Python package (python/magicvo/__init__.py wraps
// them in the documented API). Each call is the one the `magicvo` command makes for the same job,
// so the two give the same digits. Long calls release the GIL; arrays come in without a copy
// (frames are read in place) and go out as NumPy arrays that own their memory. Errors of every
// layer become the package's exception classes, with the CLI's message.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/function.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/pair.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include <unistd.h>

#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "core/error.hpp"
#include "datasets/footage.hpp"
#include "datasets/kitti.hpp"
#include "datasets/preflight.hpp"
#include "datasets/tum.hpp"
#include "gradcheck/checks.hpp"
#include "metrics/kitti_metrics.hpp"
#include "runtime/context.hpp"
#include "runtime/device.hpp"
#include "runtime/opencl.hpp"
#include "trainers/config.hpp"
#include "trainers/evaluation.hpp"
#include "trainers/trainer.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace magicvo::python {

namespace {

namespace fs = std::filesystem;

// A NumPy array that owns a copy of `values`, of `shape`.
template <typename T>
nb::ndarray<nb::numpy, T> owned_array(std::vector<T> values, std::vector<size_t> shape) {
  auto* owned = new std::vector<T>(std::move(values));
  nb::capsule owner(owned, [](void* p) noexcept { delete static_cast<std::vector<T>*>(p); });
  return nb::ndarray<nb::numpy, T>(owned->data(), shape.size(), shape.data(), owner);
}

nb::ndarray<nb::numpy, double> poses_array(const std::vector<Pose>& poses) {
  std::vector<double> values;
  values.reserve(poses.size() * 12);
  for (const Pose& pose : poses)
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 4; ++c) values.push_back(pose(r, c));
  return owned_array(std::move(values), {poses.size(), 3, 4});
}

using PosesIn = nb::ndarray<const double, nb::shape<-1, 3, 4>, nb::c_contig, nb::device::cpu>;

std::vector<Pose> poses_of(const PosesIn& array) {
  std::vector<Pose> poses(array.shape(0), Pose::Identity());
  const double* v = array.data();
  for (size_t i = 0; i < poses.size(); ++i)
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 4; ++c) poses[i](r, c) = v[i * 12 + size_t(r) * 4 + size_t(c)];
  return poses;
}

// The exception classes of the package, made here so that the translator below can raise them
// with their attributes (ConfigError's key, file and line).
struct ErrorClasses {
  nb::object base, config, data, device, checkpoint;
};
ErrorClasses& error_classes() {
  static ErrorClasses* classes = new ErrorClasses();  // never destroyed: Python may outlive statics
  return *classes;
}

nb::object make_error_class(nb::module_& m, const char* name, PyObject* base, const char* doc) {
  PyObject* type = PyErr_NewExceptionWithDoc(fmt::format("magicvo.{}", name).c_str(), doc, base, nullptr);
  if (!type) throw nb::python_error();
  nb::object cls = nb::steal(type);
  m.attr(name) = cls;
  return cls;
}

void raise(const nb::object& cls, const std::string& message) { PyErr_SetString(cls.ptr(), message.c_str()); }

void translate(const std::exception_ptr& error, void*) {
  const ErrorClasses& classes = error_classes();
  try {
    std::rethrow_exception(error);
  } catch (const ConfigError& e) {
    nb::object instance = classes.config(e.what());
    instance.attr("key") = e.key().empty() ? nb::none() : nb::cast(e.key());
    instance.attr("file") = nb::cast(e.file());
    instance.attr("line") = e.line() ? nb::cast(e.line()) : nb::none();
    PyErr_SetObject(classes.config.ptr(), instance.ptr());
  } catch (const DataError& e) {
    raise(classes.data, e.what());
  } catch (const DeviceError& e) {
    raise(classes.device, e.what());
  } catch (const CheckpointError& e) {
    raise(classes.checkpoint, e.what());
  } catch (const Error& e) {
    raise(classes.base, e.what());
  } catch (const cl::Error& e) {  // an OpenCL call nobody wrapped nearer its cause
    raise(classes.device, "OpenCL: " + describe(e));
  } catch (const fs::filesystem_error& e) {
    raise(classes.base, describe(e));
  }
  // Anything else goes on to nanobind's own translation (MemoryError, ValueError, RuntimeError).
}

// Removes a folder of frames decoded for one call, however the call ends.
struct TemporaryFolder {
  fs::path path;
  explicit TemporaryFolder(const std::string& name) : path(fs::temp_directory_path() / name) {}
  ~TemporaryFolder() {
    std::error_code ignored;
    fs::remove_all(path, ignored);
  }
};

struct Device {
  std::string id, name, type, vendor, platform, version;
  uint64_t memory_bytes = 0, max_allocation_bytes = 0;
  bool fp64 = false;
};

std::vector<Device> devices() {
  std::vector<Device> out;
  for (const DeviceEntry& e : enumerate_devices())
    out.push_back({e.index_label(), e.name, e.type_label(), e.vendor, e.platform_name, e.version, e.global_memory_bytes,
                   e.max_allocation_bytes, e.fp64});
  return out;
}

// The prediction's three parts: relative poses (N-1, 6), poses (N, 3, 4), frame times (N or none).
using PredictionArrays =
    std::tuple<nb::ndarray<nb::numpy, double>, nb::ndarray<nb::numpy, double>, std::vector<double>>;

using FramesIn = nb::ndarray<const uint8_t, nb::shape<-1, -1, -1, 3>, nb::c_contig, nb::device::cpu>;

class Model {
 public:
  Model(const std::string& checkpoint, const std::string& device) : loaded_(load_trained_model(checkpoint, device)) {}

  std::string device_name() const { return loaded_.context->info().name; }
  size_t default_window() const { return loaded_.default_window(); }
  size_t input_width() const { return loaded_.config.model.input_width; }
  size_t input_height() const { return loaded_.config.model.input_height; }
  std::vector<std::tuple<std::string, std::string, bool>> config_items() const {
    std::vector<std::tuple<std::string, std::string, bool>> out;
    for (const auto& item : magicvo::config_items(loaded_.config)) out.emplace_back(item.key, item.value, item.text);
    return out;
  }

  // Parameters and buffers (float32, as on the device) under the PyTorch export's names, then the
  // model's constants (float64, as checkpoints keep them).
  std::vector<std::pair<std::string, nb::object>> state() {
    std::vector<std::pair<std::string, nb::object>> out;
    for (const auto& s : loaded_.model->state()) {
      const Shape& shape = s.value->shape();
      out.emplace_back(s.name, nb::cast(owned_array(s.value->download(), std::vector<size_t>(shape.begin(), shape.end()))));
    }
    for (const ModelConstant& c : loaded_.model->constants())
      out.emplace_back(c.name, nb::cast(owned_array(c.values, {c.values.size()})));
    return out;
  }

  PredictionArrays predict_pixels(const FramesIn& frames, int window) {
    auto pixels = std::make_shared<FramePixels>();
    pixels->data = frames.data();  // read in place: the caller holds `frames` for the call
    pixels->count = frames.shape(0), pixels->height = frames.shape(1), pixels->width = frames.shape(2);
    KittiSequence sequence;
    sequence.id = "frames";
    sequence.width = int(pixels->width), sequence.height = int(pixels->height);
    sequence.pixels = std::move(pixels);
    return arrays(predict_released(sequence, window), {});
  }

  PredictionArrays predict_files(const std::vector<std::string>& images, int window) {
    KittiSequence sequence;
    sequence.id = "frames";
    sequence.images = images;
    {
      nb::gil_scoped_release released;
      check_frames_match(images);  // frames of another size would be resized without a word (predict --images)
      sequence.times = times_from_names(images);
    }
    return arrays(predict_released(sequence, window), sequence.times);
  }

  PredictionArrays predict_video(const std::string& video, int window, std::optional<double> fps) {
    const TemporaryFolder frames(fmt::format("magicvo-python-{}-{}", ::getpid(), static_cast<const void*>(this)));
    KittiSequence sequence;
    {
      nb::gil_scoped_release released;
      // predict --video's rule: KITTI's 10 fps unless asked, every frame of a slower video.
      const Footage footage = extract_video(video, frames.path.string(), fps.value_or(10.0), fps.has_value(), std::nullopt);
      sequence.id = fs::path(video).stem().string();
      sequence.images = footage.images;
      sequence.times = footage.times;
    }
    return arrays(predict_released(sequence, window), sequence.times);
  }

 private:
  // predict's computation, with the GIL released: two threads on two models run side by side.
  SequencePrediction predict_released(const KittiSequence& sequence, int window) {
    nb::gil_scoped_release released;
    if (sequence.frames() < 2) fail_as<DataError>("predict: {} frame(s); a sequence needs at least two", sequence.frames());
    return predict_with(loaded_, sequence, window);  // the package refuses a window below -1 first
  }

  static PredictionArrays arrays(const SequencePrediction& p, std::vector<double> times) {
    std::vector<double> relative;
    for (const PoseVector& v : p.relatives) relative.insert(relative.end(), v.begin(), v.end());
    return {owned_array(std::move(relative), {p.relatives.size(), kPoseSize}), poses_array(p.poses), std::move(times)};
  }

  LoadedModel loaded_;
};

std::string metrics_json(const PosesIn& ground_truth, const PosesIn& estimate, const std::string& align) {
  const Alignment alignment = parse_enum<Alignment>(align, "align");
  const std::vector<Pose> gt = poses_of(ground_truth), est = poses_of(estimate);
  nb::gil_scoped_release released;
  return errors_json(evaluate_odometry(gt, est, alignment));
}

nb::ndarray<nb::numpy, double> read_poses(const std::string& path, const std::string& format) {
  const PoseFormat f = parse_enum<PoseFormat>(format, "format");
  return poses_array(f == PoseFormat::kTum ? read_tum_file(path).poses : read_poses_file(path));
}

void write_poses(const std::string& path, const PosesIn& poses, const std::vector<double>& times,
                 const std::string& format) {
  write_trajectory(path, poses_of(poses), times, parse_enum<PoseFormat>(format, "format"));
}

nb::dict train(const std::string& config, const std::string& config_text, const std::string& data,
               const std::string& out, const std::string& resume, size_t max_steps, const std::string& device,
               bool quiet, bool overwrite, std::optional<nb::callable> on_step) {
  TrainOptions options;
  options.config = config, options.config_text = config_text;
  options.data = data, options.out = out, options.resume = resume, options.device = device;
  options.max_steps = max_steps, options.quiet = quiet, options.overwrite = overwrite;
  // An exception in the callback stops the run as a False would (the step's checkpoint is
  // written), and is raised once the run has ended.
  std::optional<nb::python_error> callback_error;
  if (on_step)
    options.on_step = [&](const StepReport& r) {
      nb::gil_scoped_acquire held;
      try {
        const nb::object verdict = (*on_step)(r.step, r.loss, r.grad_norm, r.learning_rate, r.epoch);
        if (verdict.is_none()) return true;  // a callback that returns nothing lets the run go on
        const int truth = PyObject_IsTrue(verdict.ptr());
        if (truth < 0) throw nb::python_error();
        return truth == 1;
      } catch (nb::python_error& error) {
        callback_error.emplace(std::move(error));
        return false;
      }
    };
  TrainResult result;
  {
    nb::gil_scoped_release released;
    result = run_training(options);  // SIGINT (Ctrl-C, a notebook's interrupt) stops it after the step, with a checkpoint
  }
  if (callback_error) throw std::move(*callback_error);
  nb::dict d;
  d["interrupted"] = result.interrupted, d["signalled"] = result.signalled, d["stopped_by_caller"] = result.stopped_by_caller;
  d["last_checkpoint"] = result.last_checkpoint, d["best_checkpoint"] = result.best_checkpoint;
  d["steps"] = result.steps, d["epochs"] = result.epochs, d["seconds"] = result.seconds;
  d["best_score"] = result.best_score;
  return d;
}

std::vector<nb::dict> gradcheck(const std::string& layer, bool float32, const std::string& device) {
  GradCheckReport report;
  {
    nb::gil_scoped_release released;
    Context context = Context::open(device);
    report = run_gradient_checks(context, layer, float32);
  }
  std::vector<nb::dict> rows;
  for (const auto& [check, row] : report.rows) {
    nb::dict d;
    d["layer"] = row.layer, d["case"] = check->layer, d["description"] = check->description, d["tensor"] = row.tensor;
    d["precision"] = report.use_double ? "double" : "float";
    d["checked"] = row.checked, d["skipped"] = row.skipped;
    d["max_abs_error"] = row.max_abs_error, d["max_rel_error"] = row.max_rel_error;
    d["max_allowed"] = row.max_allowed, d["max_gradient"] = row.max_gradient;
    d["passed"] = row.passed, d["conclusive"] = row.conclusive();
    rows.push_back(std::move(d));
  }
  return rows;
}

}  // namespace

}  // namespace magicvo::python

NB_MODULE(_core, m) {
  using namespace magicvo::python;
  m.doc() = "MagicVO-CL's library calls; use the package magicvo, which documents them.";

  ErrorClasses& classes = error_classes();
  classes.base = make_error_class(m, "Error", PyExc_Exception, "Every error of MagicVO-CL; the message is the CLI's.");
  classes.config = make_error_class(m, "ConfigError", classes.base.ptr(),
                                    "A configuration's key: .key (\"model.lstm_hidden\" or None), .file, .line (or None).");
  classes.data = make_error_class(m, "DataError", classes.base.ptr(),
                                  "A dataset, its frames, poses, times or calibration, or footage to predict.");
  classes.device = make_error_class(m, "DeviceError", classes.base.ptr(),
                                    "The OpenCL platform, the device, its limits or memory, or a kernel.");
  classes.checkpoint = make_error_class(m, "CheckpointError", classes.base.ptr(),
                                        "A checkpoint: missing, not one, of another version, or not matching the model.");
  nb::register_exception_translator(translate);

  nb::class_<Device>(m, "Device")
      .def_ro("id", &Device::id, "\"P:D\", as `magicvo devices` prints it and device= takes it")
      .def_ro("name", &Device::name)
      .def_ro("type", &Device::type, "\"GPU\", \"CPU\" or \"other\"")
      .def_ro("vendor", &Device::vendor)
      .def_ro("platform", &Device::platform)
      .def_ro("version", &Device::version, "CL_DEVICE_VERSION")
      .def_ro("memory_bytes", &Device::memory_bytes, "CL_DEVICE_GLOBAL_MEM_SIZE")
      .def_ro("max_allocation_bytes", &Device::max_allocation_bytes, "CL_DEVICE_MAX_MEM_ALLOC_SIZE")
      .def_ro("fp64", &Device::fp64, "whether it has cl_khr_fp64 (double-precision checks and training)")
      .def("__repr__", [](const Device& d) {
        return fmt::format("Device(id='{}', name='{}', type='{}', memory_bytes={}, fp64={})", d.id, d.name, d.type,
                           d.memory_bytes, d.fp64 ? "True" : "False");
      });
  m.def("devices", &devices);

  nb::class_<Model>(m, "Model")
      .def(nb::init<const std::string&, const std::string&>(), "checkpoint"_a, "device"_a,
           nb::call_guard<nb::gil_scoped_release>())
      .def_prop_ro("device_name", &Model::device_name)
      .def_prop_ro("default_window", &Model::default_window)
      .def_prop_ro("input_width", &Model::input_width)
      .def_prop_ro("input_height", &Model::input_height)
      .def("config_items", &Model::config_items)
      .def("state", &Model::state)
      .def("predict_pixels", &Model::predict_pixels, "frames"_a, "window"_a)
      .def("predict_files", &Model::predict_files, "images"_a, "window"_a)
      .def("predict_video", &Model::predict_video, "video"_a, "window"_a, "fps"_a.none());

  m.def("image_files_in", &magicvo::image_files_in, "folder"_a);
  m.def("metrics_json", &metrics_json, "ground_truth"_a, "estimate"_a, "align"_a);
  m.def("read_poses", &read_poses, "path"_a, "format"_a);
  m.def("write_poses", &write_poses, "path"_a, "poses"_a, "times"_a, "format"_a);
  m.def("train", &train, "config"_a, "config_text"_a, "data"_a, "out"_a, "resume"_a, "max_steps"_a, "device"_a,
        "quiet"_a, "overwrite"_a, "on_step"_a.none());
  m.def("gradcheck", &gradcheck, "layer"_a, "float32"_a, "device"_a);
}
