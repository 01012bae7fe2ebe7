# A program that uses an installed MagicVO-CL: configure with
#   cmake -S examples/predict -B build-example -DCMAKE_PREFIX_PATH=<install prefix>
cmake_minimum_required(VERSION 3.18)
project(magicvo_predict_example LANGUAGES CXX)
find_package(MagicVO 0.4 REQUIRED)
add_executable(predict_frames predict_frames.cpp)
target_link_libraries(predict_frames PRIVATE MagicVO::magicvo)
