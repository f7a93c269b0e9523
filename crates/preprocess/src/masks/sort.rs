//! The orders PyTorch's CPU sort gives, ties included: `sort(stable=True)` is a stable sort;
//! plain `sort(descending=True)` is libstdc++'s `std::sort` (introsort) over (value, index)
//! pairs compared by value only (`KeyValueCompDesc`: NaN first, then greater), which this
//! reproduces step by step so that tied scores come out in the reference's order.

/// `comp(a, b)` of `KeyValueCompDesc`: a sorts before b.
fn before(a: f64, b: f64) -> bool {
    (a.is_nan() && !b.is_nan()) || a > b
}

/// The indices of `values` in the order `torch.sort(values, descending=True, stable=True)`
/// gives.
pub fn stable_descending(values: &[f64]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&a, &b| {
        if before(values[a], values[b]) {
            std::cmp::Ordering::Less
        } else if before(values[b], values[a]) {
            std::cmp::Ordering::Greater
        } else {
            std::cmp::Ordering::Equal
        }
    });
    order
}

/// The indices of `values` in the order `torch.sort(values, descending=True)` (unstable: libstdc++
/// `std::sort`) gives.
pub fn introsort_descending(values: &[f64]) -> Vec<usize> {
    let mut items: Vec<(f64, usize)> = values.iter().copied().zip(0..).collect();
    let n = items.len();
    if n > 1 {
        let depth = 2 * (usize::BITS - 1 - n.leading_zeros()) as usize;
        introsort_loop(&mut items, 0, n, depth);
        final_insertion_sort(&mut items, 0, n);
    }
    items.into_iter().map(|(_, i)| i).collect()
}

const THRESHOLD: usize = 16;

fn lt(items: &[(f64, usize)], a: usize, b: usize) -> bool {
    before(items[a].0, items[b].0)
}

fn introsort_loop(items: &mut [(f64, usize)], first: usize, mut last: usize, mut depth: usize) {
    while last - first > THRESHOLD {
        if depth == 0 {
            heap_sort(items, first, last);
            return;
        }
        depth -= 1;
        let cut = unguarded_partition_pivot(items, first, last);
        introsort_loop(items, cut, last, depth);
        last = cut;
    }
}

fn move_median_to_first(items: &mut [(f64, usize)], result: usize, a: usize, b: usize, c: usize) {
    if lt(items, a, b) {
        if lt(items, b, c) {
            items.swap(result, b);
        } else if lt(items, a, c) {
            items.swap(result, c);
        } else {
            items.swap(result, a);
        }
    } else if lt(items, a, c) {
        items.swap(result, a);
    } else if lt(items, b, c) {
        items.swap(result, c);
    } else {
        items.swap(result, b);
    }
}

fn unguarded_partition_pivot(items: &mut [(f64, usize)], first: usize, last: usize) -> usize {
    let mid = first + (last - first) / 2;
    move_median_to_first(items, first, first + 1, mid, last - 1);
    let (mut lo, mut hi) = (first + 1, last);
    loop {
        while lt(items, lo, first) {
            lo += 1;
        }
        hi -= 1;
        while lt(items, first, hi) {
            hi -= 1;
        }
        if lo >= hi {
            return lo;
        }
        items.swap(lo, hi);
        lo += 1;
    }
}

fn insertion_sort(items: &mut [(f64, usize)], first: usize, last: usize) {
    if first == last {
        return;
    }
    for i in first + 1..last {
        if before(items[i].0, items[first].0) {
            let value = items[i];
            items.copy_within(first..i, first + 1);
            items[first] = value;
        } else {
            unguarded_linear_insert(items, i);
        }
    }
}

fn unguarded_linear_insert(items: &mut [(f64, usize)], mut last: usize) {
    let value = items[last];
    let mut next = last - 1;
    while before(value.0, items[next].0) {
        items[last] = items[next];
        last = next;
        next -= 1;
    }
    items[last] = value;
}

fn final_insertion_sort(items: &mut [(f64, usize)], first: usize, last: usize) {
    if last - first > THRESHOLD {
        insertion_sort(items, first, first + THRESHOLD);
        for i in first + THRESHOLD..last {
            unguarded_linear_insert(items, i);
        }
    } else {
        insertion_sort(items, first, last);
    }
}

// libstdc++'s heap fallback (`__partial_sort(first, last, last)`: make_heap then sort_heap).

fn adjust_heap(
    items: &mut [(f64, usize)],
    first: usize,
    mut hole: usize,
    len: usize,
    value: (f64, usize),
) {
    let top = hole;
    let mut child = hole;
    while child < (len - 1) / 2 {
        child = 2 * (child + 1);
        if before(items[first + child].0, items[first + child - 1].0) {
            child -= 1;
        }
        items[first + hole] = items[first + child];
        hole = child;
    }
    if len.is_multiple_of(2) && child == (len - 2) / 2 {
        child = 2 * (child + 1);
        items[first + hole] = items[first + child - 1];
        hole = child - 1;
    }
    // __push_heap
    let mut parent = hole.wrapping_sub(1) / 2;
    while hole > top && before(items[first + parent].0, value.0) {
        items[first + hole] = items[first + parent];
        hole = parent;
        parent = hole.wrapping_sub(1) / 2;
    }
    items[first + hole] = value;
}

fn heap_sort(items: &mut [(f64, usize)], first: usize, last: usize) {
    let len = last - first;
    if len >= 2 {
        let mut parent = (len - 2) / 2;
        loop {
            let value = items[first + parent];
            adjust_heap(items, first, parent, len, value);
            if parent == 0 {
                break;
            }
            parent -= 1;
        }
    }
    let mut end = last;
    while end - first > 1 {
        end -= 1;
        let value = items[end];
        items[end] = items[first];
        adjust_heap(items, first, 0, end - first, value);
    }
}
