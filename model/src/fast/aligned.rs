//! Buffers whose data starts on a 64-byte boundary, a cache line and an AVX-512 register: the
//! packed weights the gemm streams and the activations and scratch the steps run in.

/// A zeroed buffer whose data starts on a 64-byte boundary. It derefs to its elements.
#[derive(Debug)]
pub(crate) struct Aligned<T> {
    buf: Vec<T>,
    /// Where the aligned data starts in `buf`.
    start: usize,
    len: usize,
}

impl<T: Copy + Default> Aligned<T> {
    pub(crate) fn zeros(len: usize) -> Self {
        // Enough spare elements to start on a 64-byte boundary wherever the allocator put it.
        let spare = 64 / std::mem::size_of::<T>() - 1;
        let buf = vec![T::default(); len + spare];
        let start = buf.as_ptr().align_offset(64);
        assert!(start <= spare, "data can always be 64-byte aligned");
        Self { buf, start, len }
    }

    /// Grows to at least `len` elements, keeping the contents (it never shrinks, so a workspace
    /// allocates only until it has seen its largest batch), and returns the first `len`.
    pub(crate) fn grow(&mut self, len: usize) -> &mut [T] {
        if self.len < len {
            let mut grown = Self::zeros(len);
            grown[..self.len].copy_from_slice(self);
            *self = grown;
        }
        &mut self[..len]
    }

    pub(crate) fn as_slice(&self) -> &[T] {
        &self.buf[self.start..][..self.len]
    }

    pub(crate) fn as_mut_slice(&mut self) -> &mut [T] {
        &mut self.buf[self.start..][..self.len]
    }
}

impl<T: Copy + Default> Default for Aligned<T> {
    fn default() -> Self {
        Self::zeros(0)
    }
}

impl<T: Copy + Default> Clone for Aligned<T> {
    /// A fresh allocation has its own alignment, so the data is copied to its aligned start.
    fn clone(&self) -> Self {
        let mut copy = Self::zeros(self.len);
        copy.copy_from_slice(self);
        copy
    }
}

impl<T: Copy + Default> std::ops::Deref for Aligned<T> {
    type Target = [T];

    fn deref(&self) -> &[T] {
        self.as_slice()
    }
}

impl<T: Copy + Default> std::ops::DerefMut for Aligned<T> {
    fn deref_mut(&mut self) -> &mut [T] {
        self.as_mut_slice()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn starts_on_a_cache_line_and_keeps_its_contents_as_it_grows() {
        let mut buf = Aligned::<f32>::default();
        assert!(buf.is_empty());
        buf.grow(3).copy_from_slice(&[1.0, 2.0, 3.0]);
        // Far larger, so that the allocator moves it: the first three floats come along.
        let grown = buf.grow(1 << 20);
        assert_eq!(grown.len(), 1 << 20);
        assert_eq!(grown[..4], [1.0, 2.0, 3.0, 0.0]);
        assert_eq!(grown.as_ptr() as usize % 64, 0);
        // Asking for less returns a prefix and keeps the rest.
        assert_eq!(buf.grow(2), [1.0, 2.0]);
        assert_eq!(buf.len(), 1 << 20);
        // A clone is a fresh allocation, aligned again.
        let copy = buf.clone();
        assert_eq!(copy[..3], [1.0, 2.0, 3.0]);
        assert_eq!(copy.as_ptr() as usize % 64, 0);
    }
}
