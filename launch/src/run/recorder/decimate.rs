//! A bounded, uniformly thinned copy of a stream, for figures of runs of any length.
//!
//! It owns only the rows it keeps; it must not grow beyond its capacity, whatever the number of
//! samples offered.

/// Keeps every sample until `capacity` rows are held; then it drops every other kept row and
/// doubles its stride, and from then on keeps one sample in `stride`. The rows kept are always
/// exactly the samples whose index (from 0, in the order offered) is a multiple of the stride,
/// so they cover the whole stream uniformly, the first sample included, in their order, with
/// at most `capacity` of them (and more than `capacity / 2` once the stream is longer).
#[derive(Debug, Clone)]
pub struct Decimator<T> {
    rows: Vec<T>,
    capacity: usize,
    stride: u64,
    offered: u64,
}

impl<T> Decimator<T> {
    /// A decimator that holds at most `capacity` rows (at least 1).
    pub fn new(capacity: usize) -> Self {
        assert!(capacity >= 1, "a decimator keeps at least one row");
        Self {
            rows: Vec::new(),
            capacity,
            stride: 1,
            offered: 0,
        }
    }

    /// Offers the next sample; it is kept when its index is a multiple of the stride.
    pub fn push(&mut self, sample: T) {
        if self.due() {
            if self.rows.len() == self.capacity {
                // Row j is sample j * stride: the even rows are the multiples of 2 * stride.
                let mut j = 0usize;
                self.rows.retain(|_| {
                    j += 1;
                    j % 2 == 1
                });
                self.stride *= 2;
            }
            if self.due() {
                self.rows.push(sample);
            }
        }
        self.offered += 1;
    }

    /// Whether the next sample's index is a multiple of the stride (a power of two).
    fn due(&self) -> bool {
        self.offered & (self.stride - 1) == 0
    }

    /// The rows kept, in the order offered.
    pub fn rows(&self) -> &[T] {
        &self.rows
    }

    /// One row kept for every `stride` samples offered (a power of two).
    pub fn stride(&self) -> u64 {
        self.stride
    }

    /// Samples offered so far.
    pub fn offered(&self) -> u64 {
        self.offered
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    pub fn len(&self) -> usize {
        self.rows.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn keeps_everything_up_to_the_capacity_then_halves() {
        let mut d = Decimator::new(4);
        for i in 0..4u32 {
            d.push(i);
        }
        assert_eq!((d.rows(), d.stride()), (&[0, 1, 2, 3][..], 1));
        d.push(4);
        assert_eq!((d.rows(), d.stride()), (&[0, 2, 4][..], 2));
        for i in 5..9 {
            d.push(i);
        }
        assert_eq!((d.rows(), d.stride()), (&[0, 4, 8][..], 4));
        assert_eq!(d.offered(), 9);
    }

    #[test]
    fn a_day_at_1khz_fits_the_recorder_capacity() {
        // 24 h of telemetry at 1 kHz into the recorder's series capacity.
        let mut d = Decimator::new(crate::run::recorder::SERIES_CAPACITY);
        let n = 86_400_000u32;
        for i in 0..n {
            d.push(i);
        }
        assert_eq!(d.stride(), 1024);
        assert_eq!(d.len(), (n as usize).div_ceil(1024));
        assert!(d.len() <= crate::run::recorder::SERIES_CAPACITY);
        assert_eq!(d.rows().last(), Some(&(n - 1 - (n - 1) % 1024)));
    }

    proptest! {
        #[test]
        fn bounded_uniform_and_ordered(capacity in 1usize..80, n in 0u32..6000) {
            let mut d = Decimator::new(capacity);
            for i in 0..n {
                d.push(i);
                prop_assert!(d.len() <= capacity);
            }
            let s = d.stride();
            prop_assert!(s.is_power_of_two());
            prop_assert_eq!(d.offered(), n as u64);
            if n > 0 {
                prop_assert_eq!(d.rows()[0], 0, "the first sample is kept");
            }
            prop_assert!(d.rows().windows(2).all(|w| w[0] < w[1]), "time order kept");
            // Exactly every stride-th sample, to the end of the stream.
            let expected: Vec<u32> = (0..n).step_by(s as usize).collect();
            prop_assert_eq!(d.rows(), &expected[..]);
            if n as usize > capacity {
                prop_assert!(2 * d.len() > capacity, "more than half the capacity in use");
            }
        }
    }
}
