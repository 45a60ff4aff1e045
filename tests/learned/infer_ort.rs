//! Real ONNX Runtime (the library scripts/fetch-ort.sh fetches) on the tiny fixture model:
//! signature checks at load time, outputs, and the NaN guard.

use std::path::PathBuf;

use bevtrack::infer::{OnnxModel, Signature, Tensor, TensorSpec};

fn fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny_model.onnx")
}

fn signature() -> Signature {
    Signature {
        inputs: vec![TensorSpec::new("x", &[-1, 3])],
        outputs: vec![
            TensorSpec::new("affine", &[-1, 3]),
            TensorSpec::new("sqrt", &[-1, 3]),
        ],
    }
}

#[test]
fn runs_with_dynamic_batch() {
    let mut model = OnnxModel::load(&fixture(), &signature(), 1).expect("loads");
    for batch in [1usize, 4] {
        let data: Vec<f32> = (0..batch * 3).map(|i| i as f32).collect();
        let out = model
            .run(&[Tensor::new(vec![batch as i64, 3], data.clone()).expect("tensor")])
            .expect("runs");
        assert_eq!(out[0].shape, vec![batch as i64, 3]);
        for (y, x) in out[0].data.iter().zip(&data) {
            assert_eq!(*y, 2.0 * x + 1.0);
        }
        assert!((out[1].data[2] - 2.0f32.sqrt()).abs() < 1e-6);
    }
}

#[test]
fn nan_output_is_an_error_and_the_model_keeps_working() {
    let mut model = OnnxModel::load(&fixture(), &signature(), 1).expect("loads");
    let bad = Tensor::new(vec![1, 3], vec![1.0, -1.0, 4.0]).expect("tensor");
    let e = model.run(&[bad]).unwrap_err().to_string();
    assert!(
        e.contains("sqrt") && e.contains("non-finite") && e.contains("index 1"),
        "{e}"
    );
    let good = Tensor::new(vec![1, 3], vec![1.0, 1.0, 4.0]).expect("tensor");
    assert_eq!(
        model.run(&[good]).expect("recovers")[1].data,
        vec![1.0, 1.0, 2.0]
    );
}

#[test]
fn wrong_shape_input_is_rejected() {
    let mut model = OnnxModel::load(&fixture(), &signature(), 1).expect("loads");
    let e = model
        .run(&[Tensor::new(vec![2, 2], vec![0.0; 4]).expect("tensor")])
        .unwrap_err()
        .to_string();
    assert!(e.contains("input x") && e.contains("[2, 2]"), "{e}");
}

#[test]
fn mismatching_missing_or_corrupt_models_name_the_file_and_signature() {
    let mut wrong = signature();
    wrong.outputs[1].name = "root".into();
    let e = OnnxModel::load(&fixture(), &wrong, 1)
        .err()
        .expect("mismatch")
        .to_string();
    assert!(
        e.contains("tiny_model.onnx") && e.contains("root[-1, 3]") && e.contains("sqrt[-1, 3]"),
        "{e}"
    );

    let fixed_batch = Signature {
        inputs: vec![TensorSpec::new("x", &[1, 3])],
        ..signature()
    };
    assert!(OnnxModel::load(&fixture(), &fixed_batch, 1).is_err());

    let e = OnnxModel::load(&PathBuf::from("/nonexistent/m.onnx"), &signature(), 1)
        .err()
        .expect("missing")
        .to_string();
    assert!(
        e.contains("/nonexistent/m.onnx") && e.contains("not found"),
        "{e}"
    );

    let dir = tempfile::tempdir().expect("tempdir");
    let corrupt = dir.path().join("corrupt.onnx");
    std::fs::write(&corrupt, b"not an onnx file").expect("write");
    let e = OnnxModel::load(&corrupt, &signature(), 1)
        .err()
        .expect("corrupt")
        .to_string();
    assert!(
        e.contains("corrupt.onnx") && e.contains("cannot load"),
        "{e}"
    );
}
