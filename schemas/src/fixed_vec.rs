//! `FixedVec`: a fixed-capacity, `#[repr(C)]` vector that lives inside shared-memory messages.

use core::fmt;
use core::marker::PhantomData;

use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use serde::de::{SeqAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// Pushing past a message's fixed capacity. Returned instead of truncating.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CapacityError {
    /// The capacity that would have been exceeded.
    pub capacity: usize,
}

impl core::error::Error for CapacityError {}

impl fmt::Display for CapacityError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "fixed capacity of {} elements exceeded", self.capacity)
    }
}

/// A vector with inline storage for `N` elements and a length; no heap, so it can be placed in
/// shared memory. Serialises as a plain sequence of its `len` elements.
#[repr(C)]
#[derive(Clone, Copy)]
pub struct FixedVec<T: Copy, const N: usize> {
    len: u32,
    items: [T; N],
}

// SAFETY: inline array of ZeroCopySend elements plus a u32; no pointers.
unsafe impl<T: Copy + ZeroCopySend, const N: usize> ZeroCopySend for FixedVec<T, N> {}

// SAFETY: all-zero bytes are length 0 and N zeroed elements, valid when T is Zeroable; any bytes
// are some length (clamped to N by every accessor) and N elements of a type that takes any bytes.
unsafe impl<T: Copy + bytemuck::Zeroable, const N: usize> bytemuck::Zeroable for FixedVec<T, N> {}
unsafe impl<T: Copy + bytemuck::AnyBitPattern, const N: usize> bytemuck::AnyBitPattern for FixedVec<T, N> {}

impl<T: Copy + Default, const N: usize> Default for FixedVec<T, N> {
    fn default() -> Self {
        Self { len: 0, items: [T::default(); N] }
    }
}

impl<T: Copy, const N: usize> FixedVec<T, N> {
    /// The fixed capacity.
    pub const CAPACITY: usize = N;

    /// Number of valid elements (a length field from another process is never taken beyond
    /// the capacity).
    pub fn len(&self) -> usize {
        (self.len as usize).min(N)
    }

    /// True when no element is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Removes all elements (keeps the storage).
    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// Appends `value`, or returns [`CapacityError`] when full.
    pub fn push(&mut self, value: T) -> Result<(), CapacityError> {
        let len = self.len as usize;
        if len >= N {
            return Err(CapacityError { capacity: N });
        }
        self.items[len] = value;
        self.len += 1;
        Ok(())
    }

    /// Replaces the content with `values`; on overflow nothing is copied and the vector is empty.
    pub fn copy_from_slice(&mut self, values: &[T]) -> Result<(), CapacityError> {
        if values.len() > N {
            self.len = 0;
            return Err(CapacityError { capacity: N });
        }
        self.items[..values.len()].copy_from_slice(values);
        self.len = values.len() as u32;
        Ok(())
    }

    /// Shortens to `len` elements (no-op when already shorter).
    pub fn truncate(&mut self, len: usize) {
        if len < self.len as usize {
            self.len = len as u32;
        }
    }

    /// The valid elements.
    pub fn as_slice(&self) -> &[T] {
        // `len` can come from another process; never trust it beyond the capacity.
        &self.items[..(self.len as usize).min(N)]
    }

    /// The valid elements, mutable.
    pub fn as_mut_slice(&mut self) -> &mut [T] {
        let len = (self.len as usize).min(N);
        &mut self.items[..len]
    }

    /// True when the stored length is within capacity (false only for corrupt shared memory).
    pub fn is_consistent(&self) -> bool {
        (self.len as usize) <= N
    }
}

impl<T: Copy, const N: usize> core::ops::Deref for FixedVec<T, N> {
    type Target = [T];
    fn deref(&self) -> &[T] {
        self.as_slice()
    }
}

impl<T: Copy + fmt::Debug, const N: usize> fmt::Debug for FixedVec<T, N> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_list().entries(self.as_slice()).finish()
    }
}

impl<T: Copy + PartialEq, const N: usize> PartialEq for FixedVec<T, N> {
    fn eq(&self, other: &Self) -> bool {
        self.as_slice() == other.as_slice()
    }
}

impl<T: Copy + Serialize, const N: usize> Serialize for FixedVec<T, N> {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_seq(self.as_slice())
    }
}

impl<'de, T: Copy + Default + Deserialize<'de>, const N: usize> Deserialize<'de> for FixedVec<T, N> {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct SeqVisitor<T, const N: usize>(PhantomData<T>);
        impl<'de, T: Copy + Default + Deserialize<'de>, const N: usize> Visitor<'de> for SeqVisitor<T, N> {
            type Value = FixedVec<T, N>;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                write!(f, "a sequence of at most {N} elements")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
                let mut out = FixedVec::<T, N>::default();
                while let Some(value) = seq.next_element()? {
                    out.push(value).map_err(|_| serde::de::Error::invalid_length(N + 1, &self))?;
                }
                Ok(out)
            }
        }
        deserializer.deserialize_seq(SeqVisitor::<T, N>(PhantomData))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn push_past_capacity_is_an_error_not_a_truncation() {
        let mut v = FixedVec::<u16, 2>::default();
        v.push(1).unwrap();
        v.push(2).unwrap();
        assert_eq!(v.push(3), Err(CapacityError { capacity: 2 }));
        assert_eq!(v.as_slice(), &[1, 2]);
        assert!(v.copy_from_slice(&[1, 2, 3]).is_err());
        assert!(v.is_empty());
    }

    #[test]
    fn postcard_round_trip_and_overflow_rejected() {
        let mut v = FixedVec::<f32, 4>::default();
        v.copy_from_slice(&[1.0, 2.5, f32::NAN]).unwrap();
        let bytes = postcard::to_stdvec(&v).unwrap();
        let back: FixedVec<f32, 4> = postcard::from_bytes(&bytes).unwrap();
        assert_eq!(back.len(), 3);
        assert_eq!(back[1], 2.5);
        assert!(back[2].is_nan());
        let five = postcard::to_stdvec(&[1.0f32, 2.0, 3.0, 4.0, 5.0].as_slice()).unwrap();
        assert!(postcard::from_bytes::<FixedVec<f32, 4>>(&five).is_err());
    }
}
