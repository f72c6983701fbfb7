//! Every public entry of pcm-num that takes several slices or shapes, called with wrong
//! shapes: a clean panic with a message naming the function and the sizes (on every kernel
//! path, since the checks must come before any SIMD kernel), or a `NumError`.
//!
//! The entries with a single slice and no shape (`sigmoid_inplace`, `tanh_inplace`, `scale`,
//! `sum_sq`, `all_finite`) have no shape to get wrong.

use pcm_num::{
    axpy, dot, gemm, gemm_rows, lstm_cell, with_kernel_path, Adam, AdamConfig, KernelPath,
    NumError, Par, View, ViewMut,
};
use std::panic::{catch_unwind, AssertUnwindSafe};

/// The message `f` panics with (fails the test if it returns).
fn panic_message(f: impl FnOnce()) -> String {
    let err = catch_unwind(AssertUnwindSafe(f)).expect_err("expected a panic");
    if let Some(s) = err.downcast_ref::<String>() {
        s.clone()
    } else if let Some(s) = err.downcast_ref::<&str>() {
        (*s).to_string()
    } else {
        panic!("panic payload is not a string")
    }
}

/// Asserts that `f` panics, on every kernel path, with a message containing each of `parts`.
fn assert_panics(parts: &[&str], f: impl Fn()) {
    for path in [KernelPath::Auto, KernelPath::Avx2, KernelPath::Fallback] {
        let msg = with_kernel_path(path, || panic_message(&f));
        for p in parts {
            assert!(
                msg.contains(p),
                "{path:?}: panic message {msg:?} lacks {p:?}"
            );
        }
    }
}

#[test]
fn views_reject_short_data_small_strides_and_overflow() {
    let d = [0.0f32; 5];
    assert_panics(
        &["View: 2x3 (stride 3) needs 6 elements, slice has 5"],
        || {
            View::new(&d, 2, 3);
        },
    );
    assert_panics(&["View: stride 2 < cols 3"], || {
        View::with_stride(&d, 1, 3, 2);
    });
    assert_panics(&["View: 3x1 (stride", "overflows usize"], || {
        View::with_stride(&d, 3, 1, usize::MAX / 2 + 1);
    });
    assert_panics(
        &["ViewMut: 2x3 (stride 3) needs 6 elements, slice has 5"],
        || {
            let mut m = [0.0f64; 5];
            ViewMut::new(&mut m, 2, 3);
        },
    );
    assert_panics(&["ViewMut: stride 1 < cols 2"], || {
        let mut m = [0.0f64; 5];
        ViewMut::with_stride(&mut m, 2, 2, 1);
    });
    assert_panics(&["ViewMut: 2x1 (stride", "overflows usize"], || {
        let mut m = [0.0f32; 1];
        ViewMut::with_stride(&mut m, 2, 1, usize::MAX);
    });
}

#[test]
fn gemm_rejects_mismatched_shapes() {
    fn run<T: pcm_num::Float>(a: (usize, usize, bool), b: (usize, usize, bool), c: (usize, usize)) {
        let (da, db) = (vec![T::ZERO; a.0 * a.1], vec![T::ZERO; b.0 * b.1]);
        let mut dc = vec![T::ZERO; c.0 * c.1];
        let (va, vb) = (View::new(&da, a.0, a.1), View::new(&db, b.0, b.1));
        gemm(
            T::ONE,
            if a.2 { va.t() } else { va },
            if b.2 { vb.t() } else { vb },
            T::ZERO,
            ViewMut::new(&mut dc, c.0, c.1),
            Par::Seq,
        );
    }
    let msg = "gemm: shape mismatch: op(A) 2x3, op(B) 2x3, C 2x3";
    assert_panics(&[msg], || run::<f32>((2, 3, false), (2, 3, false), (2, 3)));
    assert_panics(&[msg], || run::<f64>((2, 3, false), (2, 3, false), (2, 3)));
    assert_panics(
        &["gemm: shape mismatch: op(A) 3x2, op(B) 2x4, C 2x4"],
        || run::<f32>((2, 3, true), (2, 4, false), (2, 4)),
    );
    assert_panics(
        &["gemm: shape mismatch: op(A) 2x3, op(B) 3x4, C 2x5"],
        || run::<f32>((2, 3, false), (4, 3, true), (2, 5)),
    );
    assert_panics(
        &["gemm: shape mismatch: op(A) 2x0, op(B) 0x4, C 3x4"],
        || run::<f64>((2, 0, false), (0, 4, false), (3, 4)),
    );
}

#[test]
fn gemm_rows_rejects_mismatched_shapes() {
    fn run<T: pcm_num::Float>(a: (usize, usize, bool), b: (usize, usize), c: (usize, usize)) {
        let (da, db) = (vec![T::ZERO; a.0 * a.1], vec![T::ZERO; b.0 * b.1]);
        let mut dc = vec![T::ZERO; c.0 * c.1];
        let va = View::new(&da, a.0, a.1);
        gemm_rows(
            if a.2 { va.t() } else { va },
            View::new(&db, b.0, b.1),
            ViewMut::new(&mut dc, c.0, c.1),
            false,
        );
    }
    // The inner dimensions differ (B has fewer rows than A has columns: the out-of-bounds read
    // an unchecked kernel would do).
    let msg = "gemm_rows: shape mismatch: A 4x64, B 2x80, C 4x80";
    assert_panics(&[msg], || run::<f32>((4, 64, false), (2, 80), (4, 80)));
    assert_panics(&[msg], || run::<f64>((4, 64, false), (2, 80), (4, 80)));
    // C too small, in rows or columns (an out-of-bounds write).
    assert_panics(
        &["gemm_rows: shape mismatch: A 6x8, B 8x33, C 5x33"],
        || run::<f32>((6, 8, false), (8, 33), (5, 33)),
    );
    assert_panics(
        &["gemm_rows: shape mismatch: A 6x8, B 8x33, C 6x32"],
        || run::<f32>((6, 8, false), (8, 33), (6, 32)),
    );
    assert_panics(&["gemm_rows: shape mismatch: A 3x2, B 3x4, C 3x4"], || {
        run::<f32>((2, 3, true), (3, 4), (3, 4))
    });
    // Empty inner dimension with a mismatched C is still a mismatch.
    assert_panics(&["gemm_rows: shape mismatch: A 2x0, B 0x4, C 2x3"], || {
        run::<f32>((2, 0, false), (0, 4), (2, 3))
    });
}

#[test]
fn lstm_cell_rejects_mismatched_lengths() {
    fn run<T: pcm_num::Float>(na: usize, nb: usize, nc: usize, nh: usize) {
        let (a, b) = (vec![T::ZERO; na], vec![T::ZERO; nb]);
        let (mut c, mut h) = (vec![T::ZERO; nc], vec![T::ZERO; nh]);
        lstm_cell(&a, &b, &mut c, &mut h, false, T::ZERO);
    }
    let need = "(need a, bias ≥ 4·h = 68, c = h)";
    // a short (out-of-bounds read of the gate row).
    assert_panics(
        &["lstm_cell: shape mismatch: a 67, bias 68, c 17, h 17", need],
        || run::<f32>(67, 68, 17, 17),
    );
    assert_panics(
        &["lstm_cell: shape mismatch: a 67, bias 68, c 17, h 17", need],
        || run::<f64>(67, 68, 17, 17),
    );
    // bias short.
    assert_panics(
        &["lstm_cell: shape mismatch: a 68, bias 4, c 17, h 17"],
        || run::<f32>(68, 4, 17, 17),
    );
    // c shorter than h (an out-of-bounds write of the cell state), and longer.
    assert_panics(
        &["lstm_cell: shape mismatch: a 68, bias 68, c 16, h 17"],
        || run::<f32>(68, 68, 16, 17),
    );
    assert_panics(
        &["lstm_cell: shape mismatch: a 64, bias 64, c 17, h 16"],
        || run::<f32>(64, 64, 17, 16),
    );
    // Empty slices everywhere but one.
    assert_panics(
        &["lstm_cell: shape mismatch: a 0, bias 0, c 0, h 1"],
        || run::<f32>(0, 0, 0, 1),
    );
}

#[test]
fn vector_kernels_reject_mismatched_lengths() {
    assert_panics(&["dot: lengths differ"], || {
        dot(&[1.0f32, 2.0], &[1.0]);
    });
    assert_panics(&["axpy: lengths differ"], || {
        let mut y = [0.0f64; 3];
        axpy(1.0, &[1.0, 2.0], &mut y);
    });
}

#[test]
fn adam_step_returns_an_error_for_mismatched_lengths() {
    let mut opt = Adam::<f32>::new(AdamConfig::default(), 3);
    let mut p = [1.0f32, 2.0, 3.0];
    let e = opt.step(&mut p[..2], &[0.1, 0.1, 0.1]).unwrap_err();
    assert_eq!(
        e,
        NumError::Length {
            what: "Adam::step params",
            expected: 3,
            got: 2
        }
    );
    assert_eq!(
        e.to_string(),
        "length mismatch in Adam::step params: expected 3, got 2"
    );
    let e = opt.step(&mut p, &[0.1; 4]).unwrap_err();
    assert_eq!(
        e.to_string(),
        "length mismatch in Adam::step grads: expected 3, got 4"
    );
    assert_eq!(p, [1.0, 2.0, 3.0]);
    assert_eq!(opt.steps(), 0);
}
