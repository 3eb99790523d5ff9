// An epoch's sample order without a stored permutation: a keyed bijection of
// [0, n) computed from (key, index) alone, so every engine and every split of
// the work into workgroups draws the same order and nothing is uploaded but
// the key. Four Feistel rounds of pcg_hash permute the smallest domain of 2^2h
// indices that holds n (h bits a half); an index the rounds take outside
// [0, n) goes through them again (cycle walking) until it lands inside, which
// keeps the map a bijection of [0, n). The domain is under 4n, so the expected
// walk is under 4 passes (2 for n a power of two).
// CPU twin: src/cpu/shuffle.rs.

// #import shared/rng

struct Shuffle {
    n: u32,
    half_bits: u32,
    mask: u32,
    k0: u32,
    k1: u32,
    k2: u32,
    k3: u32,
}

fn shuffle_new(key: u32, n: u32) -> Shuffle {
    let bits = 32u - countLeadingZeros(max(n, 2u) - 1u);
    let h = (bits + 1u) / 2u;
    let k0 = pcg_hash(key);
    let k1 = pcg_hash(k0);
    let k2 = pcg_hash(k1);
    let k3 = pcg_hash(k2);
    return Shuffle(n, h, (1u << h) - 1u, k0, k1, k2, k3);
}

// Position i (below s.n) of the order: the sample index drawn there.
fn shuffle_index(s: Shuffle, i: u32) -> u32 {
    var x = i;
    loop {
        var l = x >> s.half_bits;
        var r = x & s.mask;
        l ^= pcg_hash(r ^ s.k0) & s.mask;
        r ^= pcg_hash(l ^ s.k1) & s.mask;
        l ^= pcg_hash(r ^ s.k2) & s.mask;
        r ^= pcg_hash(l ^ s.k3) & s.mask;
        x = (l << s.half_bits) | r;
        if x < s.n {
            break;
        }
    }
    return x;
}
