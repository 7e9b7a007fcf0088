//! ATen operators that tch does not bind with the arguments the networks need, called through
//! the small C interface of `native/ops.cpp` (compiled by this crate's build script against the
//! same libtorch).

use std::ffi::{CStr, c_char, c_void};

use tch::{TchError, Tensor};
use torch_sys::C_tensor;

unsafe extern "C" {
    fn rh_leaky_relu(x: *const c_void, slope: f64, out: *mut *mut c_void, err: *mut c_char, err_len: usize) -> i32;
}

/// ATen's `leaky_relu(x, slope)`: one pass forward and one backward, with autograd.
pub fn leaky_relu(x: &Tensor, slope: f64) -> Result<Tensor, TchError> {
    let mut out: *mut c_void = std::ptr::null_mut();
    let mut err = [0 as c_char; 512];
    // SAFETY: `x.as_ptr()` is tch's live handle to an `at::Tensor` (`x` outlives the call, which
    // only reads it); `out` and `err` are valid for writes of one pointer and `err.len()` bytes;
    // the C side catches every C++ exception and NUL-terminates `err`.
    let status = unsafe { rh_leaky_relu(x.as_ptr() as *const c_void, slope, &mut out, err.as_mut_ptr(), err.len()) };
    if status != 0 || out.is_null() {
        // SAFETY: the C side wrote a NUL-terminated message into `err` (zeroed before the call).
        let message = unsafe { CStr::from_ptr(err.as_ptr()) }.to_string_lossy().into_owned();
        return Err(TchError::Torch(format!("leaky_relu: {message}")));
    }
    // SAFETY: on success `out` is a fresh heap `at::Tensor` that only this handle owns; tch's
    // `Tensor` frees it on drop, as for its own results.
    Ok(unsafe { Tensor::from_ptr(out as *mut C_tensor) })
}
