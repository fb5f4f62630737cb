//! Unit tests of the parent module.

use super::*;
use crate::archive::RangeRead;

async fn exercise(store: Arc<dyn BlobStore>) {
    let mut w = store.begin_put("textures/a.bin").await.unwrap();
    w.write(Bytes::from_static(b"hello ")).await.unwrap();
    w.write(Bytes::from_static(b"world")).await.unwrap();
    // Not visible before commit.
    assert!(matches!(
        store.size("textures/a.bin").await,
        Err(StoreError::BlobNotFound(_))
    ));
    assert_eq!(w.commit().await.unwrap(), 11);
    assert_eq!(store.size("textures/a.bin").await.unwrap(), 11);
    assert_eq!(
        &store.read_range("textures/a.bin", 6..11).await.unwrap()[..],
        b"world"
    );
    assert!(matches!(
        store.read_range("textures/a.bin", 6..12).await,
        Err(StoreError::BadRange { size: 11, .. })
    ));
    // Committed writes leave nothing under tmp/.
    assert!(store.list(TMP_PREFIX).await.unwrap().is_empty());

    let mut w = store.begin_put("textures/b.bin").await.unwrap();
    w.write(Bytes::from_static(b"partial")).await.unwrap();
    w.abort().await.unwrap();
    assert!(matches!(
        store.size("textures/b.bin").await,
        Err(StoreError::BlobNotFound(_))
    ));

    let spool = tempfile::tempdir().unwrap();
    let file = spool.path().join("upload");
    std::fs::write(&file, b"0123456789").unwrap();
    assert_eq!(store.put_file("captures/c", &file).await.unwrap(), 10);
    assert!(!file.exists(), "put_file consumes the file");
    let listed = store.list("captures").await.unwrap();
    assert_eq!(listed.len(), 1);
    assert_eq!((listed[0].key.as_str(), listed[0].size), ("captures/c", 10));

    let copy = store.local_copy("captures/c", spool.path()).await.unwrap();
    assert_eq!(std::fs::read(&copy.path).unwrap(), b"0123456789");
    let copy_path = copy.path.clone();
    let temporary = copy.temporary;
    drop(copy);
    assert_eq!(
        copy_path.exists(),
        !temporary,
        "downloaded copies go away, local files stay"
    );

    let src = BlobSource::open(store.clone(), "captures/c").await.unwrap();
    let read = tokio::task::spawn_blocking(move || (src.read_range(2..5).unwrap(), src.read_range(8..11)))
        .await
        .unwrap();
    assert_eq!(read.0, b"234");
    assert_eq!(read.1.unwrap_err().kind(), std::io::ErrorKind::UnexpectedEof);

    store.delete("captures/c").await.unwrap();
    store.delete("captures/c").await.unwrap();
    assert!(store.list("captures").await.unwrap().is_empty());
}

#[tokio::test]
async fn local_folder_store_semantics() {
    let dir = tempfile::tempdir().unwrap();
    let store = Arc::new(ObjectBlobStore::local(dir.path()).unwrap());
    assert!(store.local_path("x").is_some());
    exercise(store).await;
}

#[tokio::test]
async fn object_store_semantics_without_local_files() {
    let store = Arc::new(ObjectBlobStore::from_url("memory://").unwrap());
    assert!(store.local_path("x").is_none());
    exercise(store).await;
}

#[tokio::test]
async fn s3_store_semantics() {
    let Some(bucket) = crate::store::testing::S3TestBucket::create().await else {
        return;
    };
    let store = Arc::new(bucket.store("relume/unit").unwrap());
    assert!(store.local_path("x").is_none());
    exercise(store).await;
    // Everything lives under the URL's prefix; nothing is left but the
    // committed blob (no temporary copies, no aborted uploads).
    assert_eq!(
        bucket.keys().await,
        vec!["relume/unit/textures/a.bin".to_string()]
    );
}

#[tokio::test]
async fn s3_multipart_writes_are_invisible_until_complete_and_aborts_leave_nothing() {
    let Some(bucket) = crate::store::testing::S3TestBucket::create().await else {
        return;
    };
    let store = bucket.store("p").unwrap();
    // 12 MiB: three parts of the multipart upload (5 + 5 + 2 MiB).
    let data: Vec<u8> = (0..12u32 << 20)
        .map(|i| (i.wrapping_mul(7) % 251) as u8)
        .collect();
    let mut w = store.begin_put("textures/big.pmtiles").await.unwrap();
    for chunk in data.chunks(1 << 20) {
        w.write(Bytes::copy_from_slice(chunk)).await.unwrap();
    }
    assert!(matches!(
        store.size("textures/big.pmtiles").await,
        Err(StoreError::BlobNotFound(_))
    ));
    assert!(store.list("textures").await.unwrap().is_empty());
    assert_eq!(w.commit().await.unwrap(), 12 << 20);
    assert_eq!(store.size("textures/big.pmtiles").await.unwrap(), 12 << 20);
    // Ranged reads, across part boundaries too.
    for r in [0..1u64, (5 << 20) - 3..(5 << 20) + 3, (12 << 20) - 10..12 << 20] {
        let got = store.read_range("textures/big.pmtiles", r.clone()).await.unwrap();
        assert_eq!(&got[..], &data[r.start as usize..r.end as usize]);
    }
    let src = BlobSource::open(Arc::new(store.clone()), "textures/big.pmtiles")
        .await
        .unwrap();
    assert_eq!(src.size(), 12 << 20);
    assert_eq!(
        &src.read_range_async(100..200).await.unwrap()[..],
        &data[100..200]
    );
    assert!(matches!(
        src.read_range_async(100..(12 << 20) + 1).await,
        Err(StoreError::BadRange { .. })
    ));

    // An aborted write after a part went up, and one dropped without commit
    // or abort (a crash): neither leaves a visible object.
    let mut w = store.begin_put("textures/aborted.pmtiles").await.unwrap();
    w.write(Bytes::from(data[..6 << 20].to_vec())).await.unwrap();
    w.abort().await.unwrap();
    let mut w = store.begin_put("textures/dropped.pmtiles").await.unwrap();
    w.write(Bytes::from(data[..6 << 20].to_vec())).await.unwrap();
    drop(w);
    for key in ["textures/aborted.pmtiles", "textures/dropped.pmtiles"] {
        assert!(
            matches!(store.size(key).await, Err(StoreError::BlobNotFound(_))),
            "{key}"
        );
    }
    let listed = store.list("textures").await.unwrap();
    assert_eq!(
        listed
            .iter()
            .map(|b| (b.key.as_str(), b.size))
            .collect::<Vec<_>>(),
        vec![("textures/big.pmtiles", 12 << 20)]
    );
    assert_eq!(bucket.keys().await, vec!["p/textures/big.pmtiles".to_string()]);
    store.delete("textures/big.pmtiles").await.unwrap();
    store.delete("textures/big.pmtiles").await.unwrap();
    assert!(bucket.keys().await.is_empty());
}

#[test]
fn unsupported_urls_are_refused() {
    assert!(matches!(
        ObjectBlobStore::from_url("ftp://host/x"),
        Err(StoreError::BadUrl { .. })
    ));
    assert!(matches!(
        ObjectBlobStore::from_url("not a url"),
        Err(StoreError::BadUrl { .. })
    ));
}
