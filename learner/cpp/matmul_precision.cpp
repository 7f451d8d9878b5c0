// The one libtorch setting the learner needs that tch does not bind:
// at::globalContext().setFloat32MatmulPrecision, the C++ side of PyTorch's
// torch.set_float32_matmul_precision. Exceptions must not cross into Rust, so they become a
// return code.
#include <ATen/Context.h>

extern "C" int mpcnav_set_float32_matmul_precision(const char* mode) {
  try {
    at::globalContext().setFloat32MatmulPrecision(mode);
    return 0;
  } catch (...) {
    return 1;
  }
}
