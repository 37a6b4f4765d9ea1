//! Hot loops compiled for AVX2 when the CPU has it. The analysis kernel's per-chunk loops are
//! written without branches so that the compiler vectorizes them; x86-64's baseline SSE2 gives
//! two f64 lanes, AVX2 four. The operations are the same IEEE ones either way (no FMA, which
//! Rust never contracts to), so the results are the same bits whichever runs.

/// `avx2_or_baseline!(pub fn name(args) -> R = generic);` defines `name`, which runs `generic`
/// (an `#[inline(always)]` function, so that it is compiled into each caller) built with AVX2
/// enabled when the CPU has it, and as built otherwise.
macro_rules! avx2_or_baseline {
    ($vis:vis fn $name:ident($($a:ident: $t:ty),* $(,)?) $(-> $r:ty)? = $generic:path) => {
        $vis fn $name($($a: $t),*) $(-> $r)? {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                unsafe fn avx2($($a: $t),*) $(-> $r)? {
                    $generic($($a),*)
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: the CPU has AVX2 (checked just above), all `avx2` requires.
                    return unsafe { avx2($($a),*) };
                }
            }
            $generic($($a),*)
        }
    };
}

pub(crate) use avx2_or_baseline;
