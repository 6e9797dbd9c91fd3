//! The bench's iceoryx2 service type: `ipc::Service` with one change, an owner-only global
//! management segment.
//!
//! iceoryx2 0.10 builds each node's global management segment (a shared-memory node counter,
//! `src/node/global_management_segment.rs`) with a hard-coded `enable_global_access(true)`: it
//! is created owner-write, initialised, then `fchmod`ed to 0666. A umask cannot narrow that
//! (fchmod ignores it), and no config reaches it, so between that fchmod and the bench's own
//! chmod to 0600 another local user could open the segment read-write and keep the handle
//! (issue 27, item 1). Here the persistent dynamic storage is posix shared memory that ignores
//! the request for global access, so the segment is never open to another user, not even
//! for a moment; every other storage, and the file format, is iceoryx2's own. Upstream
//! would need `enable_global_access` to follow the config; until then this type carries it.

use core::fmt::Debug;
use core::mem::MaybeUninit;
use core::ptr::NonNull;
use core::time::Duration;

use iceoryx2::service::internal::ServiceInternal;
use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use iceoryx2_bb_memory::bump_allocator::BumpAllocator;
use iceoryx2_bb_posix::file::AccessMode;
use iceoryx2_bb_system_types::file_name::FileName;
use iceoryx2_bb_system_types::path::Path;
use iceoryx2_cal::dynamic_storage::posix_shared_memory as shm;
use iceoryx2_cal::dynamic_storage::{
    DynamicStorage, DynamicStorageBuilder, DynamicStorageCreateError, DynamicStorageOpenError,
    DynamicStorageOpenOrCreateError,
};
use iceoryx2_cal::named_concept::{
    NamedConcept, NamedConceptBuilder, NamedConceptDoesExistError, NamedConceptListError, NamedConceptMgmt,
    NamedConceptPathHintRemoveError, NamedConceptRemoveError,
};
use iceoryx2_cal::shm_allocator::bump_allocator::BumpAllocator as ShmBumpAllocator;
use iceoryx2_cal::shm_allocator::pool_allocator::PoolAllocator;
use iceoryx2_cal::*;

/// iceoryx2's `ipc::Service`, but with [`OwnerOnly`] as its persistent dynamic storage.
#[derive(Debug, Clone)]
pub struct Service {}

impl iceoryx2::service::Service for Service {
    type StaticStorage = static_storage::recommended::Ipc;
    type ConfigSerializer = serialize::recommended::Recommended;
    type PersistentDynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> = OwnerOnly<T>;
    type Bag = bag::recommended::Recommended;
    type DynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> = dynamic_storage::recommended::Ipc<T>;
    type ServiceNameHasher = hash::recommended::Recommended;
    type SharedMemory = shared_memory::recommended::Ipc<PoolAllocator>;
    type ResizableSharedMemory = resizable_shared_memory::recommended::Ipc<PoolAllocator>;
    type Connection = zero_copy_connection::recommended::Ipc;
    type Event = event::recommended::Ipc;
    type Monitoring = monitoring::recommended::Ipc;
    type Reactor = reactor::recommended::Ipc;
    type ArcThreadSafetyPolicy<T: Send + Debug + Abandonable> = arc_sync_policy::single_threaded::SingleThreaded<T>;
    type BlackboardMgmt<KeyType: Send + Sync + Debug + ZeroCopySend + 'static> =
        dynamic_storage::recommended::Ipc<KeyType>;
    type BlackboardPayload = shared_memory::recommended::Ipc<ShmBumpAllocator>;
    type UniqueId = iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
}

impl ServiceInternal<Service> for Service {}

/// Posix shared memory that is always owner-only (0600 once initialised).
#[derive(Debug)]
pub struct OwnerOnly<T: Send + Sync + Debug + ZeroCopySend>(shm::Storage<T>);

/// Builder of [`OwnerOnly`]: iceoryx2's, with global access refused.
#[derive(Debug)]
pub struct OwnerOnlyBuilder<'b, T: Send + Sync + Debug + ZeroCopySend>(shm::Builder<'b, T>);

impl<T: Send + Sync + Debug + ZeroCopySend> NamedConceptBuilder<OwnerOnly<T>> for OwnerOnlyBuilder<'_, T> {
    fn new(name: &FileName) -> Self {
        Self(<shm::Builder<'_, T> as NamedConceptBuilder<shm::Storage<T>>>::new(name))
    }
    fn config(self, config: &shm::Configuration<T>) -> Self {
        Self(self.0.config(config))
    }
}

impl<'b, T: Send + Sync + Debug + ZeroCopySend> DynamicStorageBuilder<'b, T, OwnerOnly<T>> for OwnerOnlyBuilder<'b, T> {
    fn has_ownership(self, value: bool) -> Self {
        Self(self.0.has_ownership(value))
    }
    /// The point of this type: whatever is asked, the segment stays owner-only.
    fn enable_global_access(self, _value: bool) -> Self {
        Self(self.0.enable_global_access(false))
    }
    fn supplementary_size(self, value: usize) -> Self {
        Self(self.0.supplementary_size(value))
    }
    fn timeout(self, value: Duration) -> Self {
        Self(self.0.timeout(value))
    }
    fn initializer<F: FnMut(&mut MaybeUninit<T>, &mut BumpAllocator) -> bool + 'b>(self, value: F) -> Self {
        Self(self.0.initializer(value))
    }
    fn create(self) -> Result<OwnerOnly<T>, DynamicStorageCreateError> {
        self.0.create().map(OwnerOnly)
    }
    fn open(self, access_mode: AccessMode) -> Result<OwnerOnly<T>, DynamicStorageOpenError> {
        self.0.open(access_mode).map(OwnerOnly)
    }
    fn open_or_create(self) -> Result<OwnerOnly<T>, DynamicStorageOpenOrCreateError> {
        self.0.open_or_create().map(OwnerOnly)
    }
}

impl<T: Send + Sync + Debug + ZeroCopySend> NamedConcept for OwnerOnly<T> {
    fn name(&self) -> &FileName {
        self.0.name()
    }
}

// The three unsafe trait methods below only forward to the wrapped storage, under the same
// contract; iceoryx2's traits declare them unsafe.
#[allow(unsafe_code)]
impl<T: Send + Sync + Debug + ZeroCopySend> NamedConceptMgmt for OwnerOnly<T> {
    type Configuration = shm::Configuration<T>;

    unsafe fn remove_cfg(name: &FileName, cfg: &Self::Configuration) -> Result<bool, NamedConceptRemoveError> {
        // SAFETY: the caller's contract is the same as the wrapped storage's.
        unsafe { shm::Storage::<T>::remove_cfg(name, cfg) }
    }
    fn does_exist_cfg(name: &FileName, cfg: &Self::Configuration) -> Result<bool, NamedConceptDoesExistError> {
        shm::Storage::<T>::does_exist_cfg(name, cfg)
    }
    fn list_cfg(cfg: &Self::Configuration) -> Result<Vec<FileName>, NamedConceptListError> {
        shm::Storage::<T>::list_cfg(cfg)
    }
    fn remove_path_hint(value: &Path) -> Result<(), NamedConceptPathHintRemoveError> {
        shm::Storage::<T>::remove_path_hint(value)
    }
}

#[allow(unsafe_code)]
impl<T: Send + Sync + Debug + ZeroCopySend> Abandonable for OwnerOnly<T> {
    unsafe fn abandon_in_place(this: NonNull<Self>) {
        // SAFETY: `this` is valid (the caller's contract); the field is abandoned in place and
        // the wrapper has no Drop of its own.
        unsafe { shm::Storage::<T>::abandon_in_place(NonNull::from_mut(&mut (*this.as_ptr()).0)) }
    }
}

#[allow(unsafe_code)]
impl<T: Send + Sync + Debug + ZeroCopySend> DynamicStorage<T> for OwnerOnly<T> {
    type Builder<'b> = OwnerOnlyBuilder<'b, T>;

    fn does_support_persistency() -> bool {
        shm::Storage::<T>::does_support_persistency()
    }
    fn has_ownership(&self) -> bool {
        self.0.has_ownership()
    }
    fn release_ownership(&self) {
        self.0.release_ownership()
    }
    fn acquire_ownership(&self) {
        self.0.acquire_ownership()
    }
    fn get(&self) -> &T {
        self.0.get()
    }
    unsafe fn __internal_set_type_name_in_config(config: &mut Self::Configuration, type_name: &str) {
        // SAFETY: forwarded with the caller's contract.
        unsafe { shm::Storage::<T>::__internal_set_type_name_in_config(config, type_name) }
    }
}
