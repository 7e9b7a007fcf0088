// ATen operators that tch's generated bindings leave out, called through a C interface.
//
// tch drops defaulted scalar arguments from its bindings, so `leaky_relu` there always has
// slope 0.01. The networks need 0.2: this calls ATen's own operator (one vectorised pass
// forward and one backward, with its autograd node) instead of composing it from `maximum`.
//
// A tensor crosses the interface as tch's handle, a heap-allocated `at::Tensor`; a result is
// returned the same way and owned by the caller. No C++ exception crosses it: errors come back
// as a non-zero status with the message copied into the caller's buffer.

#include <ATen/ATen.h>

#include <cstddef>
#include <cstring>
#include <exception>

namespace {

void copy_message(const char* what, char* err, std::size_t err_len) {
  if (err == nullptr || err_len == 0) return;
  std::strncpy(err, what, err_len - 1);
  err[err_len - 1] = '\0';
}

}  // namespace

extern "C" int rh_leaky_relu(const void* x, double slope, void** out, char* err, std::size_t err_len) {
  try {
    const auto* t = static_cast<const at::Tensor*>(x);
    *out = new at::Tensor(at::leaky_relu(*t, slope));
    return 0;
  } catch (const std::exception& e) {
    copy_message(e.what(), err, err_len);
  } catch (...) {
    copy_message("unknown C++ exception", err, err_len);
  }
  *out = nullptr;
  return 1;
}
