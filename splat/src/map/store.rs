//! The keyframes of a run: their frames and poses, always in memory, and their images
//! (colour and depth, 16 bytes per pixel), which a bounded store keeps for at most
//! `capacity` keyframes, the least recently used given up first and read again from the
//! sequence ([`ImageSource`]) when a window, a covisibility check, a loop verification or the
//! final refinement asks for them. The images read again are the bytes the run was given, so
//! a bounded run ends byte-identical to an unbounded one; it trades memory for reads.

use super::Keyframe;
use crate::lie::Pose;
use std::fmt;
use std::sync::{Arc, Mutex, MutexGuard};

/// A keyframe's observation: linear RGB and depth in metres (≤ 0: invalid), row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct KeyframeImages {
    /// Linear RGB.
    pub rgb: Vec<[f32; 3]>,
    /// Depth, metres (≤ 0: invalid).
    pub depth: Vec<f32>,
}

impl KeyframeImages {
    /// Bytes held: 3 colour and 1 depth f32 per pixel.
    pub fn bytes(&self) -> usize {
        self.rgb.len() * 12 + self.depth.len() * 4
    }
}

/// Where a bounded store reads a keyframe's images again: frame index → its colour and depth,
/// exactly as they were given to the run (e.g. the sequence's files, decoded the same way).
pub trait ImageSource: Send + Sync {
    /// The images of sequence frame `frame`, or why they cannot be read (naming the file).
    fn load(&self, frame: usize) -> Result<KeyframeImages, String>;
}

impl<F> ImageSource for F
where
    F: Fn(usize) -> Result<KeyframeImages, String> + Send + Sync,
{
    fn load(&self, frame: usize) -> Result<KeyframeImages, String> {
        self(frame)
    }
}

/// Keyframe images that could not be read again.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("keyframe {keyframe} (frame {frame}): reading its images again: {message}")]
pub struct ImagesError {
    /// Keyframe index.
    pub keyframe: usize,
    /// Sequence frame.
    pub frame: usize,
    /// What failed.
    pub message: String,
}

/// The images in memory: one slot per keyframe and the use clock of the least-recently-used
/// rule.
#[derive(Debug, Clone, Default)]
struct Resident {
    slots: Vec<Option<Arc<KeyframeImages>>>,
    last_use: Vec<u64>,
    clock: u64,
    /// Reads from the source so far.
    reloads: u64,
}

/// The keyframes: frame, pose and (bounded) images.
pub struct KeyframeStore {
    frames: Vec<usize>,
    poses: Vec<Pose>,
    resident: Mutex<Resident>,
    capacity: usize,
    source: Option<Arc<dyn ImageSource>>,
}

impl Default for KeyframeStore {
    fn default() -> Self {
        Self::new(0)
    }
}

impl Clone for KeyframeStore {
    fn clone(&self) -> Self {
        Self {
            frames: self.frames.clone(),
            poses: self.poses.clone(),
            resident: Mutex::new(self.lock().clone()),
            capacity: self.capacity,
            source: self.source.clone(),
        }
    }
}

impl fmt::Debug for KeyframeStore {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("KeyframeStore")
            .field("keyframes", &self.frames.len())
            .field("resident", &self.resident_count())
            .field("capacity", &self.capacity)
            .field("source", &self.source.is_some())
            .finish()
    }
}

impl From<Vec<Keyframe>> for KeyframeStore {
    fn from(keyframes: Vec<Keyframe>) -> Self {
        let mut s = Self::new(0);
        for k in keyframes {
            s.push(k);
        }
        s
    }
}

impl KeyframeStore {
    /// An empty store keeping the images of at most `capacity` keyframes once it has a source
    /// (0: all of them).
    pub fn new(capacity: usize) -> Self {
        Self {
            frames: Vec::new(),
            poses: Vec::new(),
            resident: Mutex::new(Resident::default()),
            capacity,
            source: None,
        }
    }

    /// Where given-up images are read again. Without one, every keyframe's images stay.
    pub fn set_source(&mut self, source: Arc<dyn ImageSource>) {
        self.source = Some(source);
        self.evict(&mut self.lock());
    }

    /// Reads frame `frame`'s images from the source.
    pub fn source_load(&self, frame: usize) -> Result<KeyframeImages, String> {
        match &self.source {
            Some(src) => src.load(frame),
            None => Err("no image source".into()),
        }
    }

    /// Whether it has a source.
    pub fn has_source(&self) -> bool {
        self.source.is_some()
    }

    /// The most keyframes whose images stay in memory (0: all).
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    fn lock(&self) -> MutexGuard<'_, Resident> {
        // The state stays consistent across a panic elsewhere (no invariant spans an unlock).
        self.resident.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Number of keyframes.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Sequence frame of keyframe `k`.
    pub fn frame(&self, k: usize) -> usize {
        self.frames[k]
    }

    /// Sequence frames of every keyframe.
    pub fn frames(&self) -> &[usize] {
        &self.frames
    }

    /// Camera-to-world pose of keyframe `k`.
    pub fn pose(&self, k: usize) -> Pose {
        self.poses[k]
    }

    /// Camera-to-world poses of every keyframe.
    pub fn poses(&self) -> &[Pose] {
        &self.poses
    }

    /// The poses, to move them.
    pub fn poses_mut(&mut self) -> &mut [Pose] {
        &mut self.poses
    }

    /// Appends a keyframe (its images in memory, the least recently used others given up
    /// beyond the capacity).
    pub fn push(&mut self, kf: Keyframe) {
        self.frames.push(kf.frame);
        self.poses.push(kf.c2w);
        let mut r = self.lock();
        r.clock += 1;
        let now = r.clock;
        r.slots.push(Some(kf.images));
        r.last_use.push(now);
        self.evict(&mut r);
    }

    /// Keyframe `k` with its images, read again from the source if they were given up.
    pub fn get(&self, k: usize) -> Result<Keyframe, ImagesError> {
        let (frame, c2w) = (self.frames[k], self.poses[k]);
        let mut r = self.lock();
        r.clock += 1;
        let now = r.clock;
        r.last_use[k] = now;
        let images = match &r.slots[k] {
            Some(im) => im.clone(),
            None => {
                let source = self.source.as_ref().ok_or_else(|| ImagesError {
                    keyframe: k,
                    frame,
                    message: "given up without a source to read them from".into(),
                })?;
                let im = Arc::new(source.load(frame).map_err(|message| ImagesError {
                    keyframe: k,
                    frame,
                    message,
                })?);
                r.reloads += 1;
                r.slots[k] = Some(im.clone());
                self.evict(&mut r);
                im
            }
        };
        Ok(Keyframe { frame, c2w, images })
    }

    /// Gives up the least recently used images beyond the capacity (only with a source).
    fn evict(&self, r: &mut Resident) {
        if self.capacity == 0 || self.source.is_none() {
            return;
        }
        let mut resident = r.slots.iter().filter(|s| s.is_some()).count();
        while resident > self.capacity {
            let oldest = (0..r.slots.len())
                .filter(|&k| r.slots[k].is_some())
                .min_by_key(|&k| r.last_use[k])
                .expect("more than capacity ≥ 1 resident");
            r.slots[oldest] = None;
            resident -= 1;
        }
    }

    /// Keyframes whose images are in memory.
    pub fn resident_count(&self) -> usize {
        self.lock().slots.iter().filter(|s| s.is_some()).count()
    }

    /// Bytes of the images in memory.
    pub fn resident_bytes(&self) -> usize {
        self.lock()
            .slots
            .iter()
            .flatten()
            .map(|im| im.bytes())
            .sum()
    }

    /// Images read again from the source so far.
    pub fn reloads(&self) -> u64 {
        self.lock().reloads
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    fn images(frame: usize) -> KeyframeImages {
        KeyframeImages {
            rgb: vec![[frame as f32, 0.5, 0.25]; 6],
            depth: vec![1.0 + frame as f32; 6],
        }
    }

    struct Counting(AtomicUsize);

    impl ImageSource for Counting {
        fn load(&self, frame: usize) -> Result<KeyframeImages, String> {
            self.0.fetch_add(1, Ordering::SeqCst);
            if frame == 99 {
                return Err("frame000099.png: No such file".into());
            }
            Ok(images(frame))
        }
    }

    fn keyframe(frame: usize) -> Keyframe {
        let im = images(frame);
        Keyframe::new(frame, Pose::identity(), im.rgb, im.depth)
    }

    #[test]
    fn a_bounded_store_keeps_at_most_its_capacity_and_reads_the_same_images_again() {
        let source = Arc::new(Counting(AtomicUsize::new(0)));
        let mut s = KeyframeStore::new(2);
        s.set_source(source.clone());
        for f in [0, 5, 10, 15] {
            s.push(keyframe(f));
            assert!(s.resident_count() <= 2);
        }
        assert_eq!(s.resident_count(), 2);
        assert_eq!(s.resident_bytes(), 2 * 6 * 16);
        // Keyframes 2 and 3 stayed: no read.
        for k in [2, 3] {
            assert_eq!(*s.get(k).unwrap().images, images(s.frame(k)));
        }
        assert_eq!(s.reloads(), 0);
        // 0 comes back from the source, equal to what was pushed; 2, the least recently used,
        // gives way, 3 stays.
        let kf = s.get(0).unwrap();
        assert_eq!((kf.frame, &*kf.images), (0, &images(0)));
        assert_eq!(s.reloads(), 1);
        s.get(3).unwrap();
        assert_eq!(s.reloads(), 1);
        assert_eq!(*s.get(2).unwrap().images, images(10));
        assert_eq!((s.reloads(), source.0.load(Ordering::SeqCst)), (2, 2));
        assert_eq!(s.resident_count(), 2);
    }

    #[test]
    fn an_unbounded_store_or_one_without_a_source_keeps_everything() {
        let mut s = KeyframeStore::new(0);
        s.set_source(Arc::new(Counting(AtomicUsize::new(0))));
        let mut t = KeyframeStore::new(1);
        for f in 0..5 {
            s.push(keyframe(f));
            t.push(keyframe(f));
        }
        assert_eq!((s.resident_count(), t.resident_count()), (5, 5));
    }

    #[test]
    fn an_image_that_cannot_be_read_again_names_the_keyframe_and_the_file() {
        let mut s = KeyframeStore::new(1);
        s.set_source(Arc::new(Counting(AtomicUsize::new(0))));
        s.push(keyframe(99));
        s.push(keyframe(100));
        let e = s.get(0).unwrap_err();
        assert_eq!(
            e.to_string(),
            "keyframe 0 (frame 99): reading its images again: frame000099.png: No such file"
        );
    }
}
