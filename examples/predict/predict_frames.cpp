// predict_frames CHECKPOINT FRAMES_DIR OUT.txt [DEVICE]: the camera trajectory of a folder of
// frames (sorted by name), written as a KITTI poses file, with an installed MagicVO-CL.
#include <magicvo/magicvo.hpp>

#include <algorithm>
#include <cstdio>
#include <filesystem>

int main(int argc, char** argv) {
  if (argc < 4) {
    std::fprintf(stderr, "usage: %s CHECKPOINT FRAMES_DIR OUT.txt [DEVICE]\n", argv[0]);
    return 2;
  }
  try {
    std::vector<std::string> frames;
    for (const auto& entry : std::filesystem::directory_iterator(argv[2]))
      if (entry.is_regular_file()) frames.push_back(entry.path().string());
    std::sort(frames.begin(), frames.end());
    magicvo::api::Predictor model = magicvo::api::Predictor::load(argv[1], argc > 4 ? argv[4] : "");
    const auto trajectory = model.trajectory(frames);
    magicvo::api::write_poses(argv[3], trajectory);
    std::printf("MagicVO-CL %s on %s: %zu poses written to %s\n", magicvo::api::version().c_str(),
                model.device_name().c_str(), trajectory.size(), argv[3]);
  } catch (const magicvo::api::Error& error) {
    std::fprintf(stderr, "error: %s\n", error.what());
    return 1;
  }
  return 0;
}
