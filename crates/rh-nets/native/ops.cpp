// ATen operators that tch's generated bindings leave out, and one fused autograd node, called
// through a C interface.
//
// tch drops defaulted scalar arguments from its bindings, so `leaky_relu` there always has
// slope 0.01. The networks need 0.2: this calls ATen's own operator (one vectorised pass
// forward and one backward, with its autograd node) instead of composing it from `maximum`.
// The untied bias of the networks' convolutions is the node (below).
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

// Runs `make` (which returns a tensor) and hands the result over as a new heap tensor, or
// returns 1 with the message of any exception it threw.
template <class Make>
int guarded(Make&& make, void** out, char* err, std::size_t err_len) {
  try {
    *out = new at::Tensor(make());
    return 0;
  } catch (const std::exception& e) {
    copy_message(e.what(), err, err_len);
  } catch (...) {
    copy_message("unknown C++ exception", err, err_len);
  }
  *out = nullptr;
  return 1;
}

}  // namespace

extern "C" int rh_leaky_relu(const void* x, double slope, void** out, char* err, std::size_t err_len) {
  return guarded([&] { return at::leaky_relu(*static_cast<const at::Tensor*>(x), slope); }, out, err, err_len);
}

// ---------------------------------------------------------------------------------------------
// The untied bias of a convolution, `y + bias.to(y.dtype).unsqueeze(0)`, as one autograd node.
//
// `y` is `[N, C, H, W]` and `bias` `[C, H, W]`, one value per channel and pixel. Composed from
// ATen operators, bf16 channels-last training pays for a cast of the bias, an add whose operands
// have different layouts (ATen's strided loop), and in the backward pass a reduction over the
// batch, a second cast and the gradient's accumulation: about a sixth of a decoder's training
// step. Here the forward pass is one loop that reads `y` and the fp32 bias and writes the sum,
// and the backward pass returns the incoming gradient for `y` as it is and writes the bias's
// gradient in one loop. Values follow the composed form exactly: the bias is rounded to `y`'s
// precision before the add (bf16: round to nearest even), the sum is rounded once, and the bias
// gradient is the batch sum in float, rounded to `y`'s precision, then widened (for a batch of
// one, the gradient itself).
//
// The loops serve bf16 or fp32 `y` with an fp32 bias, `y` and the gradient dense in NCHW or
// channels-last order; anything else (f64, other layouts) is computed by the composed form inside
// the same node, so the node accepts every input the composed form accepts.

#include <ATen/Parallel.h>
#include <torch/csrc/autograd/custom_function.h>

#include <algorithm>
#include <cstdint>
#include <stdexcept>
#include <type_traits>
#include <vector>

namespace {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

inline float bf16_to_float(std::uint16_t b) {
  std::uint32_t u = static_cast<std::uint32_t>(b) << 16;
  float f;
  std::memcpy(&f, &u, sizeof f);
  return f;
}

// c10::BFloat16's rounding: to nearest, ties to even; NaN to a quiet NaN.
inline std::uint16_t float_to_bf16(float f) {
  std::uint32_t u;
  std::memcpy(&u, &f, sizeof u);
  if (f != f) return UINT16_C(0x7FC0);
  return static_cast<std::uint16_t>((u + (((u >> 16) & 1U) + UINT32_C(0x7FFF))) >> 16);
}

enum class Layout { Nchw, ChannelsLast, Other };

Layout layout_of(const at::Tensor& t) {
  if (t.dim() != 4) return Layout::Other;
  if (t.is_contiguous()) return Layout::Nchw;
  if (t.is_contiguous(at::MemoryFormat::ChannelsLast)) return Layout::ChannelsLast;
  return Layout::Other;
}

// Whether the loops serve `y` (or its gradient) and a bias of `bias_kind`: bf16 or fp32 data on
// the CPU with an fp32 bias. Shapes are checked where the node is entered.
bool fast_kinds(const at::Tensor& y, at::ScalarType bias_kind) {
  const auto k = y.scalar_type();
  return (k == at::kBFloat16 || k == at::kFloat) && bias_kind == at::kFloat && y.device().is_cpu();
}

// The bias value as the composed form adds it: rounded to `y`'s precision.
template <bool Bf16>
inline float bias_value(float b) {
  if constexpr (Bf16) {
    return bf16_to_float(float_to_bf16(b));
  } else {
    return b;
  }
}

template <bool Bf16>
using Elem = std::conditional_t<Bf16, std::uint16_t, float>;

template <bool Bf16>
inline float load(Elem<Bf16> v) {
  if constexpr (Bf16) {
    return bf16_to_float(v);
  } else {
    return v;
  }
}

template <bool Bf16>
inline Elem<Bf16> store(float v) {
  if constexpr (Bf16) {
    return float_to_bf16(v);
  } else {
    return v;
  }
}

// out = y + bias, over `count` contiguous elements whose fp32 bias values are `b`.
template <bool Bf16>
__attribute__((target_clones("avx2", "default"))) void add_row(const Elem<Bf16>* y, const float* b,
                                                                 Elem<Bf16>* out, std::int64_t count) {
  for (std::int64_t i = 0; i < count; ++i) out[i] = store<Bf16>(load<Bf16>(y[i]) + bias_value<Bf16>(b[i]));
}

template <bool Bf16>
void forward_kernel(const at::Tensor& y, const at::Tensor& bias, at::Tensor& out, Layout layout) {
  const std::int64_t n = y.size(0), c = y.size(1), h = y.size(2), w = y.size(3), hw = h * w;
  const auto* yp = reinterpret_cast<const Elem<Bf16>*>(y.data_ptr());
  auto* op = reinterpret_cast<Elem<Bf16>*>(out.data_ptr());
  const float* bp = bias.data_ptr<float>();
  if (layout == Layout::Nchw) {
    // Rows of one channel: the bias row is contiguous too.
    at::parallel_for(0, n * c, 1, [&](std::int64_t begin, std::int64_t end) {
      for (std::int64_t r = begin; r < end; ++r) add_row<Bf16>(yp + r * hw, bp + (r % c) * hw, op + r * hw, hw);
    });
    return;
  }
  // Channels-last: one image row (`w` pixels of `c` channels) at a time, with that row of the
  // bias transposed into pixel-major order first.
  at::parallel_for(0, n * h, 1, [&](std::int64_t begin, std::int64_t end) {
    std::vector<float> row(static_cast<std::size_t>(w * c));
    for (std::int64_t r = begin; r < end; ++r) {
      const std::int64_t yy = r % h;
      for (std::int64_t ch = 0; ch < c; ++ch) {
        const float* src = bp + ch * hw + yy * w;
        for (std::int64_t x = 0; x < w; ++x) row[x * c + ch] = src[x];
      }
      add_row<Bf16>(yp + r * w * c, row.data(), op + r * w * c, w * c);
    }
  });
}

// grad_bias[c, y, x] = widen(round(sum over the batch of g[n, c, y, x])).
template <bool Bf16>
void backward_kernel(const at::Tensor& g, at::Tensor& gb, Layout layout) {
  const std::int64_t n = g.size(0), c = g.size(1), h = g.size(2), w = g.size(3), hw = h * w;
  const auto* gp = reinterpret_cast<const Elem<Bf16>*>(g.data_ptr());
  float* bp = gb.data_ptr<float>();
  auto finish = [](float acc) { return load<Bf16>(store<Bf16>(acc)); };
  if (layout == Layout::Nchw) {
    at::parallel_for(0, c, 1, [&](std::int64_t begin, std::int64_t end) {
      for (std::int64_t ch = begin; ch < end; ++ch) {
        float* dst = bp + ch * hw;
        for (std::int64_t i = 0; i < hw; ++i) {
          float acc = load<Bf16>(gp[ch * hw + i]);
          for (std::int64_t k = 1; k < n; ++k) acc += load<Bf16>(gp[(k * c + ch) * hw + i]);
          dst[i] = finish(acc);
        }
      }
    });
    return;
  }
  at::parallel_for(0, h, 1, [&](std::int64_t begin, std::int64_t end) {
    std::vector<float> row(static_cast<std::size_t>(w * c));
    for (std::int64_t yy = begin; yy < end; ++yy) {
      const Elem<Bf16>* src = gp + yy * w * c;
      for (std::int64_t i = 0; i < w * c; ++i) row[i] = load<Bf16>(src[i]);
      for (std::int64_t k = 1; k < n; ++k) {
        const Elem<Bf16>* s = gp + (k * h + yy) * w * c;
        for (std::int64_t i = 0; i < w * c; ++i) row[i] += load<Bf16>(s[i]);
      }
      for (std::int64_t ch = 0; ch < c; ++ch) {
        float* dst = bp + ch * hw + yy * w;
        for (std::int64_t x = 0; x < w; ++x) dst[x] = finish(row[x * c + ch]);
      }
    }
  });
}

at::Tensor bias_forward(const at::Tensor& y, const at::Tensor& bias) {
  const Layout layout = layout_of(y);
  if (layout == Layout::Other || !fast_kinds(y, bias.scalar_type()) || !bias.device().is_cpu() ||
      !bias.is_contiguous()) {
    return y + bias.to(y.scalar_type()).unsqueeze(0);
  }
  at::Tensor out = at::empty_like(y);
  if (y.scalar_type() == at::kBFloat16) {
    forward_kernel<true>(y, bias, out, layout);
  } else {
    forward_kernel<false>(y, bias, out, layout);
  }
  return out;
}

// The bias's gradient (`bias_sizes`, of `bias_kind`, on the gradient's device) from the output's.
at::Tensor bias_backward(const at::Tensor& grad, at::ScalarType bias_kind, at::IntArrayRef bias_sizes) {
  const Layout layout = layout_of(grad);
  if (layout == Layout::Other || !fast_kinds(grad, bias_kind)) return grad.sum(0).to(bias_kind);
  at::Tensor gb = at::empty(bias_sizes, grad.options().dtype(bias_kind));
  if (grad.scalar_type() == at::kBFloat16) {
    backward_kernel<true>(grad, gb, layout);
  } else {
    backward_kernel<false>(grad, gb, layout);
  }
  return gb;
}

struct UntiedBiasAdd : public torch::autograd::Function<UntiedBiasAdd> {
  static at::Tensor forward(AutogradContext* ctx, const at::Tensor& y, const at::Tensor& bias) {
    // The backward pass needs the bias's kind and shape, not its data (autograd hands it a
    // gradient of the output's kind and shape).
    ctx->saved_data["bias_kind"] = static_cast<std::int64_t>(bias.scalar_type());
    ctx->saved_data["bias_sizes"] = bias.sizes().vec();
    return bias_forward(y, bias);
  }

  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    const auto kind = static_cast<at::ScalarType>(ctx->saved_data["bias_kind"].toInt());
    const std::vector<std::int64_t> sizes = ctx->saved_data["bias_sizes"].toIntVector();
    return {grads[0], bias_backward(grads[0], kind, sizes)};
  }
};

}  // namespace

extern "C" int rh_untied_bias_add(const void* y, const void* bias, void** out, char* err, std::size_t err_len) {
  return guarded(
      [&] {
        const auto& yt = *static_cast<const at::Tensor*>(y);
        const auto& bt = *static_cast<const at::Tensor*>(bias);
        if (yt.dim() != 4 || bt.dim() != 3 || yt.size(1) != bt.size(0) || yt.size(2) != bt.size(1) ||
            yt.size(3) != bt.size(2)) {
          throw std::invalid_argument("y must be [N, C, H, W] and the bias [C, H, W]");
        }
        return UntiedBiasAdd::apply(yt, bt);
      },
      out, err, err_len);
}

// ---------------------------------------------------------------------------------------------
// A frozen (inference) decoder layer's output on its way into the next layer, in one pass:
// `z = upsample_bilinear2d(leaky_relu(y + bias, slope), [2H, 2W], align_corners = false)`.
//
// Composed from ATen operators this is three passes, each writing a fresh tensor the next reads
// back, and ATen's bilinear kernel for a channels-last map costs several times the add and the
// activation together. Here each output element is written once: a task owns a few input rows
// of one image, keeps the activated rows it needs (rows i − 1, i, i + 1) in float, and writes
// the two output rows each input row gives. The values are the composed form's up to the order
// of the interpolation's additions: the sum and the activation are rounded to `y`'s precision
// as the composed form rounds them (bf16: to nearest even), the ×2's source indices and weights
// are ATen's (`scale · (o + ½) − ½`, clamped at 0; the upper index clamped at the border), and
// the result is rounded once. A test holds it to the composed form.
//
// The loops serve CPU bf16 or fp32 `y` `[N, C, H, W]` in channels-last order with a bias
// `[1, C, H, W]` of the same kind and order, and no gradient; the composed form computes
// anything else. No autograd node: the op serves inference only. (Where no ×2 follows, ATen's
// add and activation, two vectorised passes, were as fast as one pass of this kind.)

namespace {

// Bit casts, and c10::BFloat16's rounding written with masks instead of branches or selects,
// which GCC does not vectorise: to nearest, ties to even; NaN to a quiet NaN.
inline std::uint32_t bits_of(float f) {
  std::uint32_t u;
  std::memcpy(&u, &f, sizeof u);
  return u;
}

inline float float_of(std::uint32_t u) {
  float f;
  std::memcpy(&f, &u, sizeof f);
  return f;
}

inline std::uint16_t float_to_bf16_masked(float f) {
  const std::uint32_t u = bits_of(f);
  const std::uint32_t rounded = (u + (((u >> 16) & 1U) + UINT32_C(0x7FFF))) >> 16;
  const std::uint32_t nan = 0U - static_cast<std::uint32_t>((u & UINT32_C(0x7FFFFFFF)) > UINT32_C(0x7F800000));
  return static_cast<std::uint16_t>((rounded & ~nan) | (UINT32_C(0x7FC0) & nan));
}

template <bool Bf16>
inline Elem<Bf16> store_masked(float v) {
  if constexpr (Bf16) {
    return float_to_bf16_masked(v);
  } else {
    return v;
  }
}

template <bool Bf16>
inline float round_to(float v) {
  return load<Bf16>(store_masked<Bf16>(v));
}

// ATen's LeakyReLU: `x` where `x > 0`, else `x · slope` (chosen by a mask, so that it vectorises).
inline float leaky(float x, float slope) {
  const std::uint32_t positive = 0U - static_cast<std::uint32_t>(x > 0.0f);
  return float_of((bits_of(x) & positive) | (bits_of(x * slope) & ~positive));
}

// out = leaky(y + b) over `count` elements, rounded as the composed form rounds, kept in float.
template <bool Bf16>
__attribute__((target_clones("arch=x86-64-v4", "avx2", "default"))) void activate_row(
    const Elem<Bf16>* __restrict y, const Elem<Bf16>* __restrict b, float* __restrict out, std::int64_t count,
    float slope) {
  for (std::int64_t i = 0; i < count; ++i) {
    out[i] = round_to<Bf16>(leaky(round_to<Bf16>(load<Bf16>(y[i]) + load<Bf16>(b[i])), slope));
  }
}

// v = l0 · a + l1 · b over `count` floats.
__attribute__((target_clones("arch=x86-64-v4", "avx2", "default"))) void lerp_rows(
    const float* __restrict a, const float* __restrict b, float l0, float l1, float* __restrict v,
    std::int64_t count) {
  for (std::int64_t i = 0; i < count; ++i) v[i] = l0 * a[i] + l1 * b[i];
}

// ATen's source indices and weights of output index `o` of a ×2 over `in` (align_corners = false).
struct Tap {
  std::int64_t i0, i1;
  float l0, l1;
};

inline Tap tap(std::int64_t o, std::int64_t in) {
  const float scale = static_cast<float>(in) / static_cast<float>(2 * in);
  float src = scale * (static_cast<float>(o) + 0.5f) - 0.5f;
  if (src < 0.0f) src = 0.0f;
  const std::int64_t i0 = static_cast<std::int64_t>(src);
  const std::int64_t i1 = i0 + (i0 < in - 1 ? 1 : 0);
  const float l1 = src - static_cast<float>(i0);
  return {i0, i1, 1.0f - l1, l1};
}

// One output row of the ×2 from its vertically interpolated row `v` (pixels of `c` channels).
template <bool Bf16>
__attribute__((target_clones("arch=x86-64-v4", "avx2", "default"))) void widen_row(
    const float* __restrict v, const Tap* taps, Elem<Bf16>* __restrict out, std::int64_t w_out, std::int64_t c) {
  for (std::int64_t o = 0; o < w_out; ++o) {
    const float* a = v + taps[o].i0 * c;
    const float* b = v + taps[o].i1 * c;
    Elem<Bf16>* dst = out + o * c;
    const float wa = taps[o].l0, wb = taps[o].l1;
    for (std::int64_t ch = 0; ch < c; ++ch) dst[ch] = store_masked<Bf16>(wa * a[ch] + wb * b[ch]);
  }
}

template <bool Bf16>
void activate_upsample(const at::Tensor& y, const at::Tensor& bias, at::Tensor& out, float slope) {
  const std::int64_t n = y.size(0), c = y.size(1), h = y.size(2), w = y.size(3);
  const std::int64_t row = w * c, w_out = 2 * w, row_out = w_out * c;
  const auto* yp = reinterpret_cast<const Elem<Bf16>*>(y.data_ptr());
  const auto* bp = reinterpret_cast<const Elem<Bf16>*>(bias.data_ptr());
  auto* op = reinterpret_cast<Elem<Bf16>*>(out.data_ptr());
  std::vector<Tap> taps(static_cast<std::size_t>(w_out));
  for (std::int64_t o = 0; o < w_out; ++o) taps[o] = tap(o, w);
  constexpr std::int64_t rows_per_task = 4;
  const std::int64_t tasks_per_image = (h + rows_per_task - 1) / rows_per_task;
  at::parallel_for(0, n * tasks_per_image, 1, [&](std::int64_t begin, std::int64_t end) {
    std::vector<float> act(static_cast<std::size_t>(3 * row)), v(static_cast<std::size_t>(row));
    // The input row each of the three buffers holds (−1: none). An output row reads two
    // adjacent input rows, so a buffer outside rows r − 1 .. r + 1 is always free for row r.
    std::int64_t held[3];
    auto activated = [&](std::int64_t img, std::int64_t r) -> const float* {
      for (int k = 0; k < 3; ++k)
        if (held[k] == r) return act.data() + k * row;
      int k = 0;
      while (k < 2 && held[k] != -1 && held[k] >= r - 1 && held[k] <= r + 1) ++k;
      float* dst = act.data() + k * row;
      activate_row<Bf16>(yp + (img * h + r) * row, bp + r * row, dst, row, slope);
      held[k] = r;
      return dst;
    };
    for (std::int64_t t = begin; t < end; ++t) {
      const std::int64_t img = t / tasks_per_image, first = (t % tasks_per_image) * rows_per_task;
      const std::int64_t last = std::min(h, first + rows_per_task);
      held[0] = held[1] = held[2] = -1;
      for (std::int64_t o = 2 * first; o < 2 * last; ++o) {
        const Tap t_h = tap(o, h);
        const float* a = activated(img, t_h.i0);
        const float* b = activated(img, t_h.i1);
        lerp_rows(a, b, t_h.l0, t_h.l1, v.data(), row);
        widen_row<Bf16>(v.data(), taps.data(), op + (img * 2 * h + o) * row_out, w_out, c);
      }
    }
  });
}

at::Tensor bias_leaky_upsample(const at::Tensor& y, const at::Tensor& bias, double slope) {
  if (y.dim() != 4 || bias.dim() != 4 || bias.size(0) != 1 || bias.size(1) != y.size(1) ||
      bias.size(2) != y.size(2) || bias.size(3) != y.size(3)) {
    throw std::invalid_argument("y must be [N, C, H, W] and the bias [1, C, H, W]");
  }
  const auto k = y.scalar_type();
  const bool fast = (k == at::kBFloat16 || k == at::kFloat) && bias.scalar_type() == k && y.device().is_cpu() &&
                    bias.device().is_cpu() && !y.requires_grad() && !bias.requires_grad() &&
                    layout_of(y) == Layout::ChannelsLast && layout_of(bias) == Layout::ChannelsLast;
  if (!fast) return at::upsample_bilinear2d(at::leaky_relu(y + bias, slope), {2 * y.size(2), 2 * y.size(3)}, false);
  at::Tensor out = at::empty({y.size(0), y.size(1), 2 * y.size(2), 2 * y.size(3)},
                             y.options().memory_format(at::MemoryFormat::ChannelsLast));
  const float s = static_cast<float>(slope);
  k == at::kBFloat16 ? activate_upsample<true>(y, bias, out, s) : activate_upsample<false>(y, bias, out, s);
  return out;
}

}  // namespace

extern "C" int rh_bias_leaky_upsample(const void* y, const void* bias, double slope, void** out, char* err,
                                      std::size_t err_len) {
  return guarded(
      [&] { return bias_leaky_upsample(*static_cast<const at::Tensor*>(y), *static_cast<const at::Tensor*>(bias), slope); },
      out, err, err_len);
}
