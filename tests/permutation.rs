//! The minibatch order: a permutation of every batch size (odd ones, powers of
//! two and one past them), seeded, and different per update and epoch.

use gridnav::trainer::{permutation, PermutationKey};

fn is_permutation(p: &[u32]) -> bool {
    let mut seen = vec![false; p.len()];
    for &i in p {
        if i as usize >= p.len() || seen[i as usize] {
            return false;
        }
        seen[i as usize] = true;
    }
    true
}

#[test]
fn every_batch_size_gets_a_permutation() {
    for batch in [0u32, 1, 2, 3, 7, 64, 65, 255, 1000, 4097, 524_288, 524_289] {
        let p = permutation(batch, 3, 1, 2);
        assert_eq!(p.len(), batch as usize);
        assert!(is_permutation(&p), "batch {batch}");
    }
}

#[test]
fn the_order_is_seeded_and_each_epoch_has_its_own() {
    let a = permutation(4097, 3, 1, 2);
    assert_eq!(a, permutation(4097, 3, 1, 2));
    // Index by index, as a kernel would compute it.
    let key = PermutationKey::new(4097, 3, 1, 2);
    assert_eq!(a, (0..4097).map(|i| key.index(i)).collect::<Vec<_>>());
    for other in [
        permutation(4097, 4, 1, 2),
        permutation(4097, 3, 2, 2),
        permutation(4097, 3, 1, 3),
    ] {
        let same = a.iter().zip(&other).filter(|(x, y)| x == y).count();
        // Two independent permutations share about one fixed point.
        assert!(same < 20, "{same} of 4097 places agree");
    }
}

#[test]
fn the_order_looks_shuffled() {
    // Minibatch 0 of 4 draws about a quarter of each quarter of the samples.
    let batch = 65_536u32;
    let p = permutation(batch, 1, 0, 0);
    let mut counts = [0u32; 4];
    for &i in &p[..batch as usize / 4] {
        counts[(i / (batch / 4)) as usize] += 1;
    }
    for c in counts {
        assert!((c as i64 - 4096).abs() < 300, "quarter counts {counts:?}");
    }
    // Neighbours in the order are not neighbours in the batch: a uniform
    // shuffle puts about 65535 * 31 / 65536 = 31 pairs within 16.
    let close = p.windows(2).filter(|w| w[0].abs_diff(w[1]) < 16).count();
    assert!(close < 62, "{close} neighbouring pairs within 16");
}
