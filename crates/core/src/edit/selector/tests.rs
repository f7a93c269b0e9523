use rand::{Rng, SeedableRng};
use serde_json::json;

use super::*;
use crate::edit::{DILATION_TESTS_FLOOR, DILATION_TESTS_PER_GAUSSIAN};

/// `n` Gaussians scattered in [-5, 5]³, in `clusters` clusters (a fifth unassigned) with
/// random unit features of dimension 8.
fn scene(n: usize, clusters: usize, seed: u64) -> (Field, Vec<[f32; 3]>) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let positions: Vec<[f32; 3]> = (0..n)
        .map(|_| [0, 1, 2].map(|_| rng.random_range(-5.0f32..5.0)))
        .collect();
    let cluster_ids: Vec<u16> = (0..n)
        .map(|_| {
            if rng.random_bool(0.2) {
                NO_CLUSTER
            } else {
                rng.random_range(0..clusters as u16)
            }
        })
        .collect();
    let mut cluster_sizes = vec![0u32; clusters];
    for &id in &cluster_ids {
        if id != NO_CLUSTER {
            cluster_sizes[id as usize] += 1;
        }
    }
    let dim = 8;
    let mut cluster_features = Vec::new();
    for _ in 0..clusters {
        let row: Vec<f32> = (0..dim).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt();
        cluster_features.extend(row.iter().map(|v| v / norm));
    }
    let field = Field {
        cluster_ids,
        cluster_features,
        dim,
        cluster_sizes,
        masks: Default::default(),
    };
    (field, positions)
}

fn d2(p: &[f32; 3], q: &[f32; 3]) -> f32 {
    (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)
}

/// The brute-force answers the grid's grow and shrink must give.
fn grown_brute(mask: &[bool], pos: &[[f32; 3]], r: f32) -> Vec<bool> {
    (0..mask.len())
        .map(|i| mask[i] || (0..mask.len()).any(|j| mask[j] && d2(&pos[i], &pos[j]) <= r * r))
        .collect()
}

fn shrunk_brute(mask: &[bool], pos: &[[f32; 3]], r: f32) -> Vec<bool> {
    (0..mask.len())
        .map(|i| mask[i] && !(0..mask.len()).any(|j| !mask[j] && d2(&pos[i], &pos[j]) <= r * r))
        .collect()
}

fn eval(field: &Field, pos: &[[f32; 3]], e: &SelectionExpr, emb: &[Vec<f32>]) -> Vec<bool> {
    let inputs = SelectorInputs {
        embeddings: emb,
        positions: Some(pos),
        default_mode: SelectMode::Top1,
    };
    evaluate(field, e, &inputs, &Cancel::never()).unwrap()
}

fn parse(v: serde_json::Value) -> Result<SelectionExpr, String> {
    serde_json::from_value(v).map_err(|e| e.to_string())
}

#[test]
fn every_combinator_equals_its_brute_force_reference() {
    let (field, pos) = scene(1500, 12, 5);
    let n = pos.len();
    let clusters =
        |ids: &[u16]| -> Vec<bool> { field.cluster_ids.iter().map(|c| ids.contains(c)).collect() };
    let in_box = |min: [f32; 3], max: [f32; 3]| -> Vec<bool> {
        pos.iter()
            .map(|p| (0..3).all(|k| min[k] <= p[k] && p[k] <= max[k]))
            .collect()
    };
    let in_sphere =
        |c: [f32; 3], r: f32| -> Vec<bool> { pos.iter().map(|p| d2(p, &c) <= r * r).collect() };
    let a = clusters(&[0, 3, 5]);
    let b = in_box([-2.0, -4.0, -1.0], [3.0, 2.0, 4.5]);
    let c = in_sphere([1.0, -1.0, 0.5], 2.5);
    let idx: Vec<u32> = (0..n as u32).filter(|i| i % 7 == 0).collect();
    let d: Vec<bool> = (0..n).map(|i| i % 7 == 0).collect();
    let ea = parse(json!({"clusters": [0, 3, 5]})).unwrap();
    let eb = parse(json!({"box": {"min": [-2, -4, -1], "max": [3, 2, 4.5]}})).unwrap();
    let ec = parse(json!({"sphere": {"centre": [1, -1, 0.5], "radius": 2.5}})).unwrap();
    let ed = SelectionExpr::Indices(idx);
    let and =
        |x: &[bool], y: &[bool]| -> Vec<bool> { x.iter().zip(y).map(|(p, q)| *p && *q).collect() };
    let or =
        |x: &[bool], y: &[bool]| -> Vec<bool> { x.iter().zip(y).map(|(p, q)| *p || *q).collect() };
    let minus =
        |x: &[bool], y: &[bool]| -> Vec<bool> { x.iter().zip(y).map(|(p, q)| *p && !*q).collect() };
    assert_eq!(eval(&field, &pos, &ea, &[]), a);
    assert_eq!(eval(&field, &pos, &eb, &[]), b);
    assert_eq!(eval(&field, &pos, &ec, &[]), c);
    assert!(b.iter().any(|&x| x) && c.iter().any(|&x| x) && !b.iter().all(|&x| x));
    let u = SelectionExpr::Union(vec![ea.clone(), eb.clone(), ed.clone()]);
    assert_eq!(eval(&field, &pos, &u, &[]), or(&or(&a, &b), &d));
    let i = SelectionExpr::Intersection(vec![ea.clone(), eb.clone(), ec.clone()]);
    assert_eq!(eval(&field, &pos, &i, &[]), and(&and(&a, &b), &c));
    let m = SelectionExpr::Difference(Box::new(u.clone()), Box::new(ec.clone()));
    let want_m = minus(&or(&or(&a, &b), &d), &c);
    assert_eq!(eval(&field, &pos, &m, &[]), want_m);
    for r in [0.2f32, 0.5, 0.9] {
        let g = SelectionExpr::Grow {
            radius: r,
            of: Box::new(m.clone()),
        };
        let want_g = grown_brute(&want_m, &pos, r);
        assert_eq!(eval(&field, &pos, &g, &[]), want_g, "grow {r}");
        assert!(count(&want_g) > count(&want_m), "grow {r} adds none");
        let s = SelectionExpr::Shrink {
            radius: r,
            of: Box::new(m.clone()),
        };
        let want_s = shrunk_brute(&want_m, &pos, r);
        assert_eq!(eval(&field, &pos, &s, &[]), want_s, "shrink {r}");
        // The test can fail: shrinking removes some, keeps some.
        let (before, after) = (count(&want_m), count(&want_s));
        assert!(
            after > 0 && after < before,
            "shrink {r}: {before} → {after}"
        );
    }
    // Shrinking a sphere by r leaves about the sphere of radius 2.5 − r: never a Gaussian
    // farther than 2.5 − r from the centre with an unselected one beyond.
    let s = SelectionExpr::Shrink {
        radius: 0.5,
        of: Box::new(ec),
    };
    let got = eval(&field, &pos, &s, &[]);
    assert_eq!(got, shrunk_brute(&c, &pos, 0.5));
}

fn count(m: &[bool]) -> usize {
    m.iter().filter(|&&x| x).count()
}

#[test]
fn query_leaves_take_their_embeddings_in_order_and_the_default_mode() {
    let (field, pos) = scene(800, 10, 2);
    let e = parse(json!({"union": [
        {"text": "chair", "mode": "top1"},
        {"difference": [{"embedding": [1, 0, 0, 0, 0, 0, 0, 0]}, {"text": "table", "mode": "multi", "delta": 0.2}]}
    ]}))
    .unwrap();
    let leaves = e.query_leaves();
    assert_eq!(leaves.len(), 3);
    assert_eq!(leaves[0], &QueryLeaf::Text("chair".into()));
    assert!(matches!(leaves[1], QueryLeaf::Embedding(v) if v.len() == 8));
    assert_eq!(leaves[2], &QueryLeaf::Text("table".into()));
    let q: Vec<Vec<f32>> = (0..3).map(|k| field.cluster_feature(k).to_vec()).collect();
    let one = |emb: &[f32], mode| -> Vec<bool> {
        leaf_mask(
            &field,
            &Selector::Query {
                embedding: emb.to_vec(),
                mode,
            },
        )
        .unwrap()
    };
    let multi = SelectMode::Multi { delta: 0.2 };
    for default in [SelectMode::Top1, SelectMode::Multi { delta: 0.3 }] {
        let inputs = SelectorInputs {
            embeddings: &q,
            positions: Some(&pos),
            default_mode: default,
        };
        let got = evaluate(&field, &e, &inputs, &Cancel::never()).unwrap();
        let (a, b, c) = (
            one(&q[0], SelectMode::Top1),
            one(&q[1], default),
            one(&q[2], multi),
        );
        let want: Vec<bool> = (0..pos.len()).map(|i| a[i] || (b[i] && !c[i])).collect();
        assert_eq!(got, want);
    }
    let inputs = SelectorInputs {
        embeddings: &q[..2],
        positions: None,
        default_mode: SelectMode::Top1,
    };
    let err = evaluate(&field, &e, &inputs, &Cancel::never()).unwrap_err();
    assert!(err.to_string().contains("2 embeddings"), "{err}");
}

#[test]
fn the_flat_form_reads_as_before_and_everything_round_trips() {
    let flat = parse(json!({"text": "cup", "mode": "multi", "dilate": 0.01})).unwrap();
    assert_eq!(
        flat,
        SelectionExpr::Grow {
            radius: 0.01,
            of: Box::new(SelectionExpr::Query {
                query: QueryLeaf::Text("cup".into()),
                mode: Some(SelectMode::Multi {
                    delta: crate::query::DEFAULT_MULTI_DELTA
                }),
            }),
        }
    );
    assert_eq!(
        parse(json!({"clusters": [3, 1]})).unwrap(),
        SelectionExpr::Clusters(vec![3, 1])
    );
    let combined = json!({"difference": [
        {"union": [{"text": "sofa", "mode": "top1"}, {"clusters": [2]}, {"indices": [4, 4, 9], "dilate": 0.5}]},
        {"shrink": {"radius": 0.2, "of": {"intersection": [
            {"box": {"min": [0, 0, 0], "max": [1, 1, 1]}},
            {"sphere": {"center": [0.5, 0.5, 0.5], "radius": 1}}
        ]}}}
    ]});
    let e = parse(combined).unwrap();
    let back = serde_json::to_value(&e).unwrap();
    assert_eq!(parse(back.clone()).unwrap(), e);
    assert_eq!(back["difference"][0]["union"][2]["dilate"], json!(0.5));
    // A record's compact form counts distinct indices.
    assert_eq!(
        e.to_json(true)["difference"][0]["union"][2],
        json!({"indices_count": 2, "dilate": 0.5})
    );
    assert!(e.has_indices() && e.needs_positions());
    assert!(!SelectionExpr::Clusters(vec![1]).needs_positions());
}

#[test]
fn malformed_expressions_are_refused_while_parsing() {
    for (body, want) in [
        (json!({"clusters": [0], "indices": [1]}), "exactly one"),
        (json!({}), "exactly one"),
        (json!({"clusters": [0], "mode": "multi"}), "mode and delta"),
        (json!({"text": "a", "delta": 0.1}), "multi only"),
        (
            json!({"text": "a", "mode": "top1", "delta": 0.1}),
            "multi only",
        ),
        (json!({"text": "a", "mode": "multi", "delta": -1}), "delta"),
        (
            json!({"union": [{"clusters": [0]}], "dilate": 0.1}),
            "dilate applies to a leaf",
        ),
        (
            json!({"union": [{"clusters": [0]}], "clusters": [1]}),
            "exactly one",
        ),
        (json!({"difference": [{"clusters": [0]}]}), "two selections"),
        (
            json!({"difference": [{"clusters": [0]}, {"clusters": [1]}, {"clusters": [2]}]}),
            "two selections",
        ),
        (json!({"grow": {"radius": 1}}), "of"),
        (json!({"grow": {"of": {"clusters": [0]}}}), "radius"),
        (
            json!({"grow": {"radius": 1, "of": {"clusters": [0]}, "by": 2}}),
            "by",
        ),
        (json!({"box": {"min": [0, 0, 0]}}), "max"),
        (json!({"box": {"min": [0, 0], "max": [1, 1, 1]}}), ""),
        (
            json!({"sphere": {"centre": [0, 0, 0], "radius": 1, "x": 1}}),
            "x",
        ),
        (json!({"melt": 1}), "melt"),
        (json!({"union": {"clusters": [0]}}), "list"),
    ] {
        let err = parse(body.clone()).unwrap_err();
        assert!(err.contains(want), "{body}: {err}");
    }
    // A key given twice is one field twice, not the last one winning.
    let twice = r#"{"clusters": [0], "clusters": [1]}"#;
    let err = serde_json::from_str::<SelectionExpr>(twice).unwrap_err();
    assert!(err.to_string().contains("duplicate"), "{err}");
}

#[test]
fn a_hostile_expression_is_refused_at_its_bound_not_at_its_end() {
    // 10 000 levels: refused at level MAX_DEPTH + 1 (no stack overflow, no 128-level limit).
    let deep = format!(
        "{}{{\"clusters\": [0]}}{}",
        "{\"grow\": {\"radius\": 1, \"of\": ".repeat(10_000),
        "}}".repeat(10_000)
    );
    let err = serde_json::from_str::<SelectionExpr>(&deep)
        .unwrap_err()
        .to_string();
    assert!(err.contains(&format!("deeper than {MAX_DEPTH}")), "{err}");
    let deep_union = format!(
        "{}{{\"clusters\": [0]}}{}",
        "{\"union\": [".repeat(10_000),
        "]}".repeat(10_000)
    );
    let err = serde_json::from_str::<SelectionExpr>(&deep_union)
        .unwrap_err()
        .to_string();
    assert!(err.contains("deeper than"), "{err}");
    // A million leaves: refused at leaf MAX_NODES, parsing stops there.
    let wide = format!(
        "{{\"union\": [{}{{\"clusters\": [0]}}]}}",
        "{\"clusters\": [0]},".repeat(1_000_000)
    );
    let started = std::time::Instant::now();
    let err = serde_json::from_str::<SelectionExpr>(&wide)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains(&format!("more than {MAX_NODES} nodes")),
        "{err}"
    );
    assert!(
        started.elapsed().as_secs_f64() < 1.0,
        "{:?}",
        started.elapsed()
    );
    // At the bounds exactly: accepted.
    let mut e = SelectionExpr::Clusters(vec![0]);
    for _ in 1..MAX_DEPTH {
        e = SelectionExpr::Union(vec![e]);
    }
    let at_depth = serde_json::to_string(&e).unwrap();
    assert_eq!(serde_json::from_str::<SelectionExpr>(&at_depth).unwrap(), e);
    let at_nodes = SelectionExpr::Union(vec![SelectionExpr::Clusters(vec![0]); MAX_NODES - 1]);
    let json = serde_json::to_string(&at_nodes).unwrap();
    assert_eq!(
        serde_json::from_str::<SelectionExpr>(&json).unwrap(),
        at_nodes
    );
    // One built in code past a bound is refused by check().
    let too_wide = SelectionExpr::Union(vec![SelectionExpr::Clusters(vec![0]); MAX_NODES]);
    assert!(too_wide.check().unwrap_err().to_string().contains("nodes"));
    let too_deep = SelectionExpr::Union(vec![e]);
    assert!(too_deep.check().unwrap_err().to_string().contains("levels"));
}

#[test]
fn meaningless_numbers_are_refused() {
    let (field, pos) = scene(100, 3, 1);
    let leaf = || Box::new(SelectionExpr::Clusters(vec![0]));
    for (e, want) in [
        (
            SelectionExpr::Box {
                min: [1.0, 0.0, 0.0],
                max: [0.0, 1.0, 1.0],
            },
            "min must be ≤ max",
        ),
        (
            SelectionExpr::Box {
                min: [f32::NAN, 0.0, 0.0],
                max: [1.0; 3],
            },
            "finite",
        ),
        (
            SelectionExpr::Sphere {
                centre: [0.0, f32::INFINITY, 0.0],
                radius: 1.0,
            },
            "finite",
        ),
        (
            SelectionExpr::Sphere {
                centre: [0.0; 3],
                radius: 0.0,
            },
            "sphere radius",
        ),
        (
            SelectionExpr::Grow {
                radius: -1.0,
                of: leaf(),
            },
            "dilation radius",
        ),
        (
            SelectionExpr::Shrink {
                radius: f32::NAN,
                of: leaf(),
            },
            "shrink radius",
        ),
        (SelectionExpr::Union(vec![]), "at least one"),
        (SelectionExpr::Intersection(vec![]), "at least one"),
        (
            SelectionExpr::Query {
                query: QueryLeaf::Text("  ".into()),
                mode: None,
            },
            "empty",
        ),
        (
            SelectionExpr::Query {
                query: QueryLeaf::Embedding(vec![0.0; 8]),
                mode: Some(SelectMode::Multi { delta: f32::NAN }),
            },
            "delta",
        ),
    ] {
        let inputs = SelectorInputs {
            embeddings: &[vec![0.0; 8]],
            positions: Some(&pos),
            default_mode: SelectMode::Top1,
        };
        let err = evaluate(&field, &e, &inputs, &Cancel::never()).unwrap_err();
        assert!(matches!(err, EditError::BadSelection(_)), "{e:?}: {err:?}");
        assert!(err.to_string().contains(want), "{e:?}: {err}");
    }
    // Positions are needed for space; none given is an error, not a panic.
    let inputs = SelectorInputs {
        embeddings: &[],
        positions: None,
        default_mode: SelectMode::Top1,
    };
    let e = SelectionExpr::Sphere {
        centre: [0.0; 3],
        radius: 1.0,
    };
    assert!(evaluate(&field, &e, &inputs, &Cancel::never()).is_err());
    // A canceled evaluation stops.
    let cancel = Cancel::new();
    cancel.cancel();
    let inputs = SelectorInputs {
        embeddings: &[],
        positions: Some(&pos),
        default_mode: SelectMode::Top1,
    };
    assert!(matches!(
        evaluate(&field, &SelectionExpr::Clusters(vec![0]), &inputs, &cancel),
        Err(EditError::Canceled(_))
    ));
}

/// Every grow and shrink of one expression share one work bound: one dilation that takes
/// about 60 % of it passes, two of them together are refused.
#[test]
fn the_grows_and_shrinks_of_one_expression_share_one_work_bound() {
    // Far corners make the grid's cells about 2 units wide; 2 × 5 800 Gaussians interleaved
    // along 0.12 units of x, farther apart than the radius: each unselected one tests every
    // selected one (5 800² ≈ 3.4e7 tests, the bound is 2^26 ≈ 6.7e7), none within the radius.
    let k = 5_800usize;
    let mut pos: Vec<[f32; 3]> = (0..2 * k).map(|i| [i as f32 * 1e-5, 0.0, 0.0]).collect();
    pos.push([1e6, 1e6, 1e6]);
    pos.push([-1e6, -1e6, -1e6]);
    let n = pos.len();
    let budget = (n as u64 * DILATION_TESTS_PER_GAUSSIAN).max(DILATION_TESTS_FLOOR);
    let one = (k * k) as u64;
    assert!(one < budget && 2 * one > budget, "{one} of {budget}");
    let field = Field {
        cluster_ids: vec![NO_CLUSTER; n],
        cluster_features: vec![1.0; 8],
        dim: 8,
        cluster_sizes: vec![0],
        masks: Default::default(),
    };
    let even = SelectionExpr::Indices((0..2 * k as u32).step_by(2).collect());
    let grow = SelectionExpr::Grow {
        radius: 1e-7,
        of: Box::new(even.clone()),
    };
    let inputs = SelectorInputs {
        embeddings: &[],
        positions: Some(&pos),
        default_mode: SelectMode::Top1,
    };
    let got = evaluate(&field, &grow, &inputs, &Cancel::never()).unwrap();
    assert_eq!(count(&got), k);
    let two = SelectionExpr::Union(vec![grow.clone(), grow]);
    let err = evaluate(&field, &two, &inputs, &Cancel::never()).unwrap_err();
    assert!(err.to_string().contains("other grows and shrinks"), "{err}");
    // A shrink is a dilation of the complement: the same bound.
    let shrink_then_grow = SelectionExpr::Grow {
        radius: 1e-7,
        of: Box::new(SelectionExpr::Shrink {
            radius: 1e-7,
            of: Box::new(even),
        }),
    };
    let err = evaluate(&field, &shrink_then_grow, &inputs, &Cancel::never()).unwrap_err();
    assert!(err.to_string().contains("distance tests"), "{err}");
}

#[test]
fn a_query_leaf_that_matched_nothing_selects_nothing() {
    let (field, pos) = scene(800, 10, 3);
    let e = parse(json!({"difference": [
        {"union": [{"text": "chair", "mode": "top1"}, {"clusters": [4]}]},
        {"text": "a purple elephant", "mode": "top1"}
    ]}))
    .unwrap();
    // Both queries land on cluster 0: plain, the difference takes the chair away again.
    let q: Vec<Vec<f32>> = vec![field.cluster_feature(0).to_vec(); 2];
    let run = |e: &SelectionExpr, emb: &[Vec<f32>]| {
        let inputs = SelectorInputs {
            embeddings: emb,
            positions: Some(&pos),
            default_mode: SelectMode::Top1,
        };
        evaluate(&field, e, &inputs, &Cancel::never()).unwrap()
    };
    let plain = run(&e, &q);
    // The subtracted query matched nothing: it takes nothing away.
    let kept = e.without_unmatched(&[true, false]);
    assert_eq!(kept.query_leaves().len(), 1);
    let got = run(&kept, &q[..1]);
    let clusters = |ids: &[u16]| leaf_mask(&field, &Selector::Clusters(ids.to_vec())).unwrap();
    let (chair, four) = (clusters(&[0]), clusters(&[4]));
    let want: Vec<bool> = (0..pos.len()).map(|i| chair[i] || four[i]).collect();
    assert_eq!(got, want);
    assert_eq!(plain, four, "plain, the chair is added and taken away");
    assert!(count(&got) > count(&plain));
    // The added one matched nothing: the union is cluster 4 alone.
    let got = run(&e.without_unmatched(&[false, false]), &[]);
    assert_eq!(got, four);
}
