//! Unchecked slice access for the hot loops.
//!
//! The point and element passes index node and element fields by ids that
//! come from [`crate::core::mesh::GridMesh::locate`] or from
//! [`crate::core::locations::Locations`] (checked to belong to the same
//! mesh), so every id is below the mesh's node count or element slots. Each
//! pass asserts once ([`covers`]) that the slices it indexes are that long,
//! then indexes without a check. The per-access checks this leaves out were
//! about a tenth of the instructions of a step. Every call site states why
//! its index is in bounds (`SAFETY:`), as the crate's lints require.

/// `&s[i]` without a bounds check.
///
/// # Safety
/// `i < s.len()`.
#[inline(always)]
pub(crate) unsafe fn at<T>(s: &[T], i: usize) -> &T {
    debug_assert!(i < s.len());
    // SAFETY: the caller's contract.
    unsafe { s.get_unchecked(i) }
}

/// `&mut s[i]` without a bounds check (see [`at`]).
///
/// # Safety
/// `i < s.len()`.
#[inline(always)]
pub(crate) unsafe fn at_mut<T>(s: &mut [T], i: usize) -> &mut T {
    debug_assert!(i < s.len());
    // SAFETY: the caller's contract.
    unsafe { s.get_unchecked_mut(i) }
}

/// Panics unless `s` has at least `n` entries (see [`at`]).
#[inline]
pub(crate) fn covers<T>(s: &[T], n: usize, what: &str) {
    assert!(s.len() >= n, "{what}: {} entries for {n}", s.len());
}
