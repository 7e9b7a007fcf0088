//! ATen operators that tch does not bind with the arguments the networks need, called through
//! the small C interface of `native/ops.cpp` (compiled by this crate's build script against the
//! same libtorch).

use std::ffi::{CStr, c_char, c_void};

use tch::{TchError, Tensor};
use torch_sys::C_tensor;

unsafe extern "C" {
    fn rh_leaky_relu(x: *const c_void, slope: f64, out: *mut *mut c_void, err: *mut c_char, err_len: usize) -> i32;
    fn rh_untied_bias_add(
        y: *const c_void,
        bias: *const c_void,
        out: *mut *mut c_void,
        err: *mut c_char,
        err_len: usize,
    ) -> i32;
    fn rh_bias_leaky_upsample(
        y: *const c_void,
        bias: *const c_void,
        slope: f64,
        out: *mut *mut c_void,
        err: *mut c_char,
        err_len: usize,
    ) -> i32;
}

/// ATen's `leaky_relu(x, slope)`: one pass forward and one backward, with autograd.
pub fn leaky_relu(x: &Tensor, slope: f64) -> Result<Tensor, TchError> {
    let mut err = [0 as c_char; 512];
    let mut out: *mut c_void = std::ptr::null_mut();
    // SAFETY: `x.as_ptr()` is tch's live handle to an `at::Tensor` (`x` outlives the call, which
    // only reads it); `out` and `err` are valid for writes of one pointer and `err.len()` bytes;
    // the C side catches every C++ exception and NUL-terminates `err`.
    let status = unsafe { rh_leaky_relu(x.as_ptr() as *const c_void, slope, &mut out, err.as_mut_ptr(), err.len()) };
    // SAFETY: as above: `status` and `out` are what the C side returned, `err` its message.
    unsafe { result("leaky_relu", status, out, &err) }
}

/// The untied bias of a convolution, `y + bias.to_kind(y.kind()).unsqueeze(0)` for `y`
/// `[N, C, H, W]` and `bias` `[C, H, W]`, as one autograd node (`native/ops.cpp`): the same
/// values and gradients, in one pass forward and one backward where `y` is bf16 or fp32 in NCHW
/// or channels-last order with an fp32 bias (the composed form inside the node otherwise).
pub fn untied_bias_add(y: &Tensor, bias: &Tensor) -> Result<Tensor, TchError> {
    let mut err = [0 as c_char; 512];
    let mut out: *mut c_void = std::ptr::null_mut();
    // SAFETY: as in `leaky_relu`: both handles are tch's live tensors, only read by the call,
    // `out` and `err` are valid for writes, and no C++ exception crosses the interface.
    let status = unsafe {
        rh_untied_bias_add(
            y.as_ptr() as *const c_void,
            bias.as_ptr() as *const c_void,
            &mut out,
            err.as_mut_ptr(),
            err.len(),
        )
    };
    // SAFETY: as above.
    unsafe { result("untied bias", status, out, &err) }
}

/// A frozen decoder layer's output on its way into the next layer, in one pass
/// (`native/ops.cpp`): `upsample_bilinear2d(leaky_relu(y + bias, slope), [2H, 2W],
/// align_corners = false)` for `y` `[N, C, H, W]` and `bias` `[1, C, H, W]`. The composed form's
/// values up to the order of the interpolation's additions where `y` and `bias` are CPU bf16 or
/// fp32 tensors of one kind in channels-last order without gradients; the composed form
/// otherwise. Inference only: no autograd node.
pub fn bias_leaky_upsample(y: &Tensor, bias: &Tensor, slope: f64) -> Result<Tensor, TchError> {
    let mut err = [0 as c_char; 512];
    let mut out: *mut c_void = std::ptr::null_mut();
    // SAFETY: as in `leaky_relu`: both handles are tch's live tensors, only read by the call,
    // `out` and `err` are valid for writes, and no C++ exception crosses the interface.
    let status = unsafe {
        rh_bias_leaky_upsample(
            y.as_ptr() as *const c_void,
            bias.as_ptr() as *const c_void,
            slope,
            &mut out,
            err.as_mut_ptr(),
            err.len(),
        )
    };
    // SAFETY: as above.
    unsafe { result("bias, LeakyReLU and x2", status, out, &err) }
}

/// A shim call's result: the tensor it returned, or its message as tch's error.
///
/// # Safety
/// `status` and `out` must be what a shim function returned and `err` the buffer it wrote
/// (zeroed before the call, so NUL-terminated either way).
unsafe fn result(op: &str, status: i32, out: *mut c_void, err: &[c_char]) -> Result<Tensor, TchError> {
    if status != 0 || out.is_null() {
        // SAFETY: the C side wrote a NUL-terminated message into `err`, or left it zeroed.
        let message = unsafe { CStr::from_ptr(err.as_ptr()) }.to_string_lossy().into_owned();
        return Err(TchError::Torch(format!("{op}: {message}")));
    }
    // SAFETY: on success `out` is a fresh heap `at::Tensor` that only this handle owns; tch's
    // `Tensor` frees it on drop, as for its own results.
    Ok(unsafe { Tensor::from_ptr(out as *mut C_tensor) })
}
