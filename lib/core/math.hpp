#pragma once
// Numeric constants shared by the library (one definition each).
namespace magicvo {

constexpr double kPi = 3.14159265358979323846;

}  // namespace magicvo
